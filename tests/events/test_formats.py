from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.errors import InputFileError
from cableflight.events import EVENT_DTYPE, detect_format, make_events, read_events, write_events


def _events(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, 5_000_000, n))
    return make_events(t, rng.integers(0, 346, n), rng.integers(0, 260, n), rng.integers(0, 2, n))


@pytest.mark.parametrize(("suffix", "fmt"), [(".npz", "npz"), (".h5", "hdf5"), (".txt", "text")])
def test_write_then_read_round_trip(tmp_path: Path, suffix: str, fmt: str) -> None:
    events = _events(2000)
    path = tmp_path / f"ev{suffix}"
    write_events(path, events, 346, 260)
    assert detect_format(path) == fmt
    rec = read_events(path)
    assert rec.format == fmt
    assert (rec.width, rec.height) == (346, 260)
    assert rec.events.dtype == EVENT_DTYPE
    np.testing.assert_array_equal(rec.events, events)
    assert rec.duration_us == int(events["t"][-1] - events["t"][0])


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 10**9), st.integers(0, 345), st.integers(0, 259), st.integers(0, 1)), max_size=50)
)
def test_text_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, rows: list[tuple[int, int, int, int]]
) -> None:
    rows.sort()
    events = make_events(*(np.array([r[k] for r in rows], dtype=np.int64) for k in range(4)))
    path = tmp_path_factory.mktemp("t") / "e.txt"
    write_events(path, events, 346, 260)
    np.testing.assert_array_equal(read_events(path).events, events)


def test_rpg_text_with_comments_and_no_sensor_size(tmp_path: Path) -> None:
    path = tmp_path / "events.txt"
    path.write_text("# RPG dataset\n0.000001 10 20 1\n\n0.5 11 21 0  # trailing\n1.25 239 179 1\n")
    rec = read_events(path)
    assert rec.width is None and rec.height is None
    assert rec.events["t"].tolist() == [1, 500_000, 1_250_000]
    assert rec.events["x"].tolist() == [10, 11, 239]
    assert rec.events["p"].tolist() == [1, 0, 1]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0.1 1 2 1\n0.2 1 2\n", "line 2: expected 4 fields"),
        ("0.1 1 2 1\n0.2 a 2 1\n", "line 2: not numbers"),
        ("0.1 1 2 1\n# c\n0.2 1 2 3\n", "line 3: polarity must be 0 or 1, got 3"),
        ("0.1 1 2 1\n0.05 1 2 1\n", "line 2: time goes backwards"),
        ("0.1 -1 2 1\n", "line 1: negative pixel coordinate"),
    ],
)
def test_bad_text_names_the_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(InputFileError, match=message):
        read_events(path)


def test_truncated_npz_is_one_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "ev.npz"
    write_events(path, _events(5000), 346, 260)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(InputFileError, match=r"corrupt or truncated \.npz"):
        read_events(path)


def test_npz_without_our_arrays(tmp_path: Path) -> None:
    path = tmp_path / "other.npz"
    np.savez(path, a=np.arange(3))
    with pytest.raises(InputFileError, match=r"missing array\(s\)"):
        read_events(path)


def test_npz_event_outside_sensor(tmp_path: Path) -> None:
    events = _events(10)
    events["x"][4] = 400
    path = tmp_path / "ev.npz"
    write_events(path, events, 346, 260)
    with pytest.raises(InputFileError, match="event 4: x = 400 lies outside the sensor"):
        read_events(path)


def test_truncated_hdf5(tmp_path: Path) -> None:
    path = tmp_path / "ev.h5"
    write_events(path, _events(20000), 346, 260)
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(InputFileError, match="HDF5"):
        read_events(path)


def test_hdf5_missing_dataset_and_dsec_layout(tmp_path: Path) -> None:
    path = tmp_path / "dsec.h5"
    events = _events(100)
    with h5py.File(path, "w") as fh:
        g = fh.create_group("events")
        for k in ("x", "y", "t"):
            g.create_dataset(k, data=events[k])
    with pytest.raises(InputFileError, match=r"lacks dataset\(s\) \['p'\]"):
        read_events(path)
    with h5py.File(path, "a") as fh:
        fh["events"].create_dataset("p", data=events["p"].astype(np.int8))
        fh.create_dataset("ms_to_idx", data=np.zeros(5, dtype=np.uint64))
    np.testing.assert_array_equal(read_events(path).events, events)


@pytest.mark.parametrize(
    ("content", "message"), [(b"", "empty file"), (b"\x00\xff\xfe binary", "unknown event file format")]
)
def test_unknown_or_empty_files(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "x.bin"
    path.write_bytes(content)
    with pytest.raises(InputFileError, match=message):
        read_events(path)


def test_missing_file_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no such file"):
        read_events(tmp_path / "none.npz")
    with pytest.raises(InputFileError, match="unknown event file suffix"):
        write_events(tmp_path / "e.xyz", _events(3), 346, 260)
