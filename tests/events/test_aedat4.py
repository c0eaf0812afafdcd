"""AEDAT 4.0: our writer and reader, and iniVation's dv-processing reading ours and writing for us."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cableflight.errors import InputFileError
from cableflight.events.formats import read_events, write_events
from cableflight.events.formats.aedat4 import LZ4, NONE, ZSTD, write_aedat4
from cableflight.events.types import EVENT_DTYPE


def _events(n: int = 45_000) -> np.ndarray:
    rng = np.random.default_rng(4)
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = np.sort(rng.integers(1_700_000_000_000_000, 1_700_000_004_000_000, n))
    e["x"], e["y"], e["p"] = rng.integers(0, 346, n), rng.integers(0, 260, n), rng.integers(0, 2, n)
    return e


@pytest.mark.parametrize("compression", [NONE, LZ4, ZSTD])
def test_round_trip_every_compression(tmp_path: Path, compression: int) -> None:
    events, path = _events(), tmp_path / "e.aedat4"
    write_aedat4(path, events, 346, 260, compression=compression)
    rec = read_events(path)
    assert rec.format == "aedat4" and (rec.width, rec.height) == (346, 260)
    np.testing.assert_array_equal(rec.events, events)


def test_dv_processing_reads_ours_and_we_read_theirs(tmp_path: Path) -> None:
    dv = pytest.importorskip("dv_processing")
    events, ours = _events(), tmp_path / "ours.aedat4"
    write_events(ours, events, 346, 260)
    recording = dv.io.MonoCameraRecording(str(ours))
    assert recording.getEventResolution() == (346, 260)
    got = []
    while (batch := recording.getNextEventBatch()) is not None:
        got.append(batch.numpy())
    theirs = np.concatenate(got)
    np.testing.assert_array_equal(theirs["timestamp"], events["t"])
    np.testing.assert_array_equal(theirs["x"], events["x"])
    np.testing.assert_array_equal(theirs["polarity"], events["p"])

    written = tmp_path / "theirs.aedat4"
    writer = dv.io.MonoCameraWriter(str(written), dv.io.MonoCameraWriter.EventOnlyConfig("DAVIS346", (346, 260)))
    store = dv.EventStore()
    for e in events[:300]:  # dv-processing builds its stores event by event; a few hundred suffice here
        store.push_back(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"]))
    writer.writeEvents(store)
    del writer  # closes the file and writes DV's data table, which our reader must stop at
    rec = read_events(written)
    np.testing.assert_array_equal(rec.events, events[:300])
    assert (rec.width, rec.height) == (346, 260)


@pytest.mark.parametrize("cut", [16, 30, 200, -7])
def test_truncated_files_are_named(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "e.aedat4"
    write_aedat4(path, _events(1000), 346, 260)
    data = path.read_bytes()
    path.write_bytes(data[:cut])  # a cut into the header, into a packet header, mid-packet, the end
    with pytest.raises(InputFileError) as err:
        read_events(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)
