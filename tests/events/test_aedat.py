"""AEDAT 3.1 and 2.0 files built byte by byte from the layouts in the facts file, read back."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from cableflight.errors import InputFileError
from cableflight.events.formats import read_events

EVENTS = [(100, 10, 20, 1), (150, 345, 259, 0), ((1 << 31) + 5, 0, 0, 1)]  # the last one past an overflow


def _aedat31(events: list[tuple[int, int, int, int]], extra_invalid: bool = True) -> bytes:
    head = b"#!AER-DAT3.1\r\n#Format: RAW\r\n#Source 1: DAVIS346B\r\n#!END-HEADER\r\n"
    out = bytearray(head)
    by_overflow: dict[int, list[tuple[int, int, int, int]]] = {}
    for e in events:
        by_overflow.setdefault(e[0] >> 31, []).append(e)
    # A special-events packet (type 0) first: to be skipped.
    out += struct.pack("<hhiiiiii", 0, 1, 8, 4, 0, 1, 1, 1) + struct.pack("<Ii", 1, 0)
    for overflow, evs in by_overflow.items():
        body = bytearray()
        for t, x, y, p in evs:
            body += struct.pack("<Ii", (x << 17) | (y << 2) | (p << 1) | 1, t & 0x7FFFFFFF)
        n = len(evs)
        if extra_invalid:
            body += struct.pack("<Ii", (5 << 17) | (5 << 2), 0)  # valid bit clear: dropped
            n += 1
        out += struct.pack("<hhiiiiii", 1, 1, 8, 4, overflow, n, n, len(evs)) + body
    return bytes(out)


def _aedat2(events: list[tuple[int, int, int, int]]) -> bytes:
    out = bytearray(b"#!AER-DAT2.0\r\n# AEChip: eu.seebetter.ini.chips.davis.Davis346red\r\n")
    for t, x, y, p in events:
        jaer_y = 259 - y  # jAER: origin bottom-left
        out += struct.pack(">Ii", (jaer_y << 22) | (x << 12) | (p << 11), t)
    out += struct.pack(">Ii", 0x80000000 | 123, 7)  # an APS sample: skipped
    out += struct.pack(">Ii", 0x400, 8)  # a special: skipped
    return bytes(out)


def test_aedat31_polarity_packets_with_overflow(tmp_path: Path) -> None:
    path = tmp_path / "r.aedat"
    path.write_bytes(_aedat31(EVENTS))
    rec = read_events(path)
    assert rec.format == "aedat3.1" and (rec.width, rec.height) == (346, 260)
    got = [(int(e["t"]), int(e["x"]), int(e["y"]), int(e["p"])) for e in rec.events]
    assert got == EVENTS


def test_aedat2_big_endian_with_origin_flip(tmp_path: Path) -> None:
    path = tmp_path / "r.aedat"
    small = [e for e in EVENTS if e[0] < 1 << 31]
    path.write_bytes(_aedat2(small))
    rec = read_events(path)
    assert rec.format == "aedat2" and (rec.width, rec.height) == (346, 260)
    np.testing.assert_array_equal(rec.events["t"], [e[0] for e in small])
    assert [(int(e["x"]), int(e["y"]), int(e["p"])) for e in rec.events] == [(e[1], e[2], e[3]) for e in small]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"#!AER-DAT3.1\r\n#Source 1: DAVIS346\r\n", "has no #!END-HEADER"),
        (_aedat31(EVENTS)[:-5], "runs past the end of the file"),
        (_aedat2(EVENTS[:2])[:-3], "stray bytes at the end"),
        (b"#!AER-DAT2.0\r\n# AEChip: Unknown\r\n", "without a known '# AEChip:'"),
    ],
)
def test_bad_aedat_files_are_named(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.aedat"
    path.write_bytes(content)
    with pytest.raises(InputFileError, match=message) as err:
        read_events(path)
    assert str(err.value).startswith(str(path))


def test_aedat_files_stream_as_they_read(tmp_path: Path) -> None:
    from cableflight.events.stream import open_events

    for name, content in (("a.aedat", _aedat31(EVENTS)), ("b.aedat", _aedat2([e for e in EVENTS if e[0] < 1 << 31]))):
        path = tmp_path / name
        path.write_bytes(content)
        f = open_events(path)
        assert (f.width, f.height) == (346, 260)
        np.testing.assert_array_equal(np.concatenate(list(f.chunks(1))), read_events(path).events)
