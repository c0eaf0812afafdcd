"""AEDAT 3.1 (cAER/libcaer) and AEDAT 2.0 (jAER) event files, read-only (see ../shared/facts/event-formats.md).

AEDAT 3.1: a text header ending `#!END-HEADER\\r\\n`, then packets, each a 28-byte little-endian header
(type, source, event size, timestamp offset, timestamp overflow, capacity, number, valid) and its events;
polarity packets (type 1) hold 8-byte events `uint32 data, int32 timestamp`: valid bit 0, polarity bit 1,
y = bits 2-16, x = bits 17-31, time = overflow << 31 | timestamp. Other packet types are skipped.
AEDAT 2.0: `#` header lines, then big-endian `int32 address, int32 timestamp` (us); for a DAVIS, bit 31 marks
APS/IMU and bit 10 specials (skipped), y = bits 22-30, x = bits 12-21, polarity bit 11. jAER puts the origin
bottom-left; events are flipped in y to the top-left origin the rest of the project uses. Whether x also
needs flipping (v2e's writer does it for a DAVIS346) is unverified, and not done.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.formats.aedat4 import bytes_left
from cableflight.events.types import EVENT_DTYPE, EventArray, Recording

__all__ = ["aedat2_resolution", "aedat31_resolution", "iter_aedat2", "iter_aedat31", "looks_like", "read_aedat2",
           "read_aedat31"]

AEDAT31_MAGIC, AEDAT2_MAGIC = b"#!AER-DAT3.1", b"#!AER-DAT2.0"
_END_HEADER = b"#!END-HEADER\r\n"
_PACKET_HEADER = np.dtype([("type", "<i2"), ("source", "<i2"), ("size", "<i4"), ("ts_offset", "<i4"),
                           ("ts_overflow", "<i4"), ("capacity", "<i4"), ("number", "<i4"), ("valid", "<i4")])
_POLARITY = np.dtype([("data", "<u4"), ("t", "<i4")])
_SENSORS = {"DAVIS346": (346, 260), "DAVIS240": (240, 180), "DVXPLORER": (640, 480), "DAVIS128": (128, 128),
            "DVS128": (128, 128), "DAVIS640": (640, 480)}


def _sensor_size(header: bytes) -> tuple[int | None, int | None]:
    text = header.decode("ascii", errors="replace").upper().replace(" ", "")
    for name, size in _SENSORS.items():
        if name in text:
            return size
    return None, None


def read_aedat31(path: Path) -> Recording:
    width, height = aedat31_resolution(path)
    chunks = list(iter_aedat31(path))
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    return Recording(events[np.argsort(events["t"], kind="stable")], width, height, "aedat3.1")


def _aedat31_header(fh: IO[bytes], path: Path) -> bytes:
    header = b""
    while not header.endswith(_END_HEADER):
        line = fh.readline()
        if not line or not line.startswith(b"#"):
            raise InputFileError(f"{path}: AEDAT 3.1 header has no #!END-HEADER line")
        header += line
    return header


def aedat31_resolution(path: Path) -> tuple[int | None, int | None]:
    with path.open("rb") as fh:
        return _sensor_size(_aedat31_header(fh, path))


def iter_aedat31(path: Path) -> Iterator[EventArray]:
    """The polarity events of each packet, read packet by packet (never the whole file)."""
    with path.open("rb") as fh:
        _aedat31_header(fh, path)
        while True:
            pos = fh.tell()
            head = fh.read(_PACKET_HEADER.itemsize)
            if not head:
                return
            if len(head) < _PACKET_HEADER.itemsize:
                raise InputFileError(f"{path}: truncated packet header at byte {pos}")
            h = np.frombuffer(head, _PACKET_HEADER, count=1)[0]
            size = int(h["size"]) * int(h["capacity"])
            if not 0 <= size <= bytes_left(fh):  # read no more than the file holds
                raise InputFileError(f"{path}: packet at byte {pos} runs past the end of the file (truncated?)")
            body = fh.read(size)
            if h["type"] == 1 and h["size"] == _POLARITY.itemsize:
                if not 0 <= int(h["number"]) <= int(h["capacity"]):
                    raise InputFileError(f"{path}: packet at byte {pos} claims more events than it holds (damaged?)")
                yield _polarity_events(np.frombuffer(body, _POLARITY, count=int(h["number"])), int(h["ts_overflow"]))


def _polarity_events(raw: np.ndarray, overflow: int) -> EventArray:
    valid = (raw["data"] & 1).astype(bool)
    raw = raw[valid]
    out = np.empty(len(raw), dtype=EVENT_DTYPE)
    out["t"] = (np.int64(overflow) << 31) | raw["t"].astype(np.int64)
    out["x"] = (raw["data"] >> 17) & 0x7FFF
    out["y"] = (raw["data"] >> 2) & 0x7FFF
    out["p"] = (raw["data"] >> 1) & 1
    return out


def read_aedat2(path: Path) -> Recording:
    width, height = aedat2_resolution(path)
    chunks = list(iter_aedat2(path))
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    return Recording(events, width, height, "aedat2")


def _aedat2_header(fh: IO[bytes], path: Path) -> tuple[int, int]:
    header = b""
    while True:
        pos = fh.tell()
        first = fh.read(1)
        fh.seek(pos)
        if first != b"#":
            break
        line = fh.readline()
        if not line.endswith(b"\n"):
            raise InputFileError(f"{path}: AEDAT 2.0 header line without an end")
        header += line
    width, height = _sensor_size(header)
    if width is None or height is None:
        raise InputFileError(f"{path}: AEDAT 2.0 without a known '# AEChip:' (DAVIS346, DAVIS240...)")
    return width, height


def aedat2_resolution(path: Path) -> tuple[int | None, int | None]:
    with path.open("rb") as fh:
        return _aedat2_header(fh, path)


def iter_aedat2(path: Path, block_events: int = 1 << 19) -> Iterator[EventArray]:
    """DVS events in blocks of 8-byte records (never the whole file)."""
    with path.open("rb") as fh:
        width, height = _aedat2_header(fh, path)
        wraps, last_t = 0, None
        while True:
            body = fh.read(8 * block_events)
            if not body:
                return
            if len(body) % 8:
                end = fh.tell()
                raise InputFileError(f"{path}: {len(body) % 8} stray bytes at the end (truncated event at byte "
                                     f"{end - len(body) % 8})")
            raw = np.frombuffer(body, dtype=[("a", ">u4"), ("t", ">u4")])
            raw = raw[(raw["a"] & 0x80000000 == 0) & (raw["a"] & 0x400 == 0)]
            t = raw["t"].astype(np.int64)
            prev = np.concatenate([[t[0] if last_t is None else last_t], t[:-1]]) if len(t) else t
            wrap_here = np.cumsum(t - prev < -(1 << 31))  # the 32-bit counter wrapped
            out = np.empty(len(raw), dtype=EVENT_DTYPE)
            out["t"] = t + ((wraps + wrap_here) << 32)
            out["x"] = (raw["a"] & 0x003FF000) >> 12
            out["y"] = (height - 1) - ((raw["a"] & 0x7FC00000) >> 22)  # bottom-left origin -> top-left
            out["p"] = (raw["a"] >> 11) & 1
            if len(t):
                wraps += int(wrap_here[-1])
                last_t = int(t[-1])
            yield out[(out["x"] < width) & (out["y"] < height)]


def looks_like(head: bytes) -> str | None:
    if head.startswith(AEDAT31_MAGIC):
        return "aedat3.1"
    if head.startswith(AEDAT2_MAGIC):
        return "aedat2"
    return None

