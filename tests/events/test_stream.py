"""open_events: resolution without reading the events, and chunks that never hold the whole file."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from cableflight.events.formats import write_events
from cableflight.events.stream import open_events
from cableflight.events.types import EVENT_DTYPE


def _events(n: int) -> np.ndarray:
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = np.arange(n, dtype=np.int64) * 3
    e["x"], e["y"], e["p"] = np.arange(n) % 346, np.arange(n) % 260, np.arange(n) % 2
    return e


@pytest.mark.parametrize("suffix", [".h5", ".aedat4", ".npz", ".txt", ".bag", ".rosbag2"])
def test_every_format_streams_the_same_events(tmp_path: Path, suffix: str) -> None:
    events = _events(50_000)
    path = tmp_path / f"e{suffix}"
    write_events(path, events, 346, 260)
    f = open_events(path)
    assert (f.width, f.height) == (346, 260) or suffix == ".txt"
    chunks = list(f.chunks(7_000))
    assert max(len(c) for c in chunks) <= 7_000
    np.testing.assert_array_equal(np.concatenate(chunks), events)
    assert f.duration_us() == int(events["t"][-1])


@pytest.mark.parametrize("suffix", [".h5", ".aedat4", ".bag", ".npz"])
def test_large_files_stream_in_bounded_memory(tmp_path: Path, suffix: str) -> None:
    n = 6_000_000  # ~80 MB of events
    path = tmp_path / f"big{suffix}"
    write_events(path, _events(n), 346, 260)
    tracemalloc.start()
    total = 0
    for chunk in open_events(path).chunks(500_000):
        total += len(chunk)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert total == n
    assert peak < 40e6  # well under the file's 80 MB of events in memory


def test_hdf5_is_written_dsec_style(tmp_path: Path) -> None:
    import h5py

    events = _events(10_000)
    events["t"] += 1_700_000_000_000_000
    path = tmp_path / "e.h5"
    write_events(path, events, 346, 260)
    with h5py.File(path, "r") as fh:
        offset, ms_to_idx, t = int(fh["t_offset"][()]), fh["ms_to_idx"][()], fh["events/t"][()]
    assert offset == int(events["t"][0]) and t[0] == 0
    k = 7
    assert t[ms_to_idx[k]] >= k * 1000 and (ms_to_idx[k] == 0 or t[ms_to_idx[k] - 1] < k * 1000)
    np.testing.assert_array_equal(np.concatenate(list(open_events(path).chunks())), events)


def test_text_blocks_keep_line_numbers_and_order_across_blocks(tmp_path: Path) -> None:
    from cableflight.errors import InputFileError
    from cableflight.events.formats.text import iter_text

    path = tmp_path / "e.txt"
    lines = ["# sensor 346 260\n"] + [f"{k / 1000:.6f} 1 2 1\n" for k in range(10)]
    lines[8] = "0.000100 1 2 1\n"  # line 9 goes back in time, in the second block of 5 lines
    path.write_text("".join(lines))
    with pytest.raises(InputFileError, match=r"e.txt: line 9: time goes backwards"):
        list(iter_text(path, block_lines=5))
    lines[8] = "0.007000 1 2 x\n"
    path.write_text("".join(lines))
    with pytest.raises(InputFileError, match=r"e.txt: line 9: not numbers"):
        list(iter_text(path, block_lines=5))
