"""ROS 1 and ROS 2 bags of dvs_msgs/EventArray: write, read back, and a damaged bag named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cableflight.errors import InputFileError
from cableflight.events.formats import read_events, write_events
from cableflight.events.types import EVENT_DTYPE


def _events(n: int) -> np.ndarray:
    rng = np.random.default_rng(2)
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = np.sort(rng.integers(1_700_000_000_000_000, 1_700_000_005_000_000, n))  # epoch us, as a driver stamps
    e["x"], e["y"], e["p"] = rng.integers(0, 346, n), rng.integers(0, 260, n), rng.integers(0, 2, n)
    return e


@pytest.mark.parametrize(("name", "fmt", "n"), [("e.bag", "rosbag", 70_000), ("e.rosbag2", "rosbag", 2_000)])
def test_bags_round_trip(tmp_path: Path, name: str, fmt: str, n: int) -> None:
    events = _events(n)
    path = tmp_path / name
    write_events(path, events, 346, 260)
    rec = read_events(path)
    assert rec.format == fmt and (rec.width, rec.height) == (346, 260)
    np.testing.assert_array_equal(rec.events, events)


def test_a_damaged_bag_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "e.bag"
    write_events(path, _events(1000), 346, 260)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputFileError, match=r"e.bag: (cannot read the bag|record at byte \d+: .* \(truncated\?\))"):
        read_events(path)


def test_a_damaged_ros2_bag_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "e.rosbag2"
    write_events(path, _events(100), 346, 260)
    (path / "metadata.yaml").write_text("garbage: [")
    with pytest.raises(InputFileError) as err:
        read_events(path)
    assert "cannot read the bag" in str(err.value) and "\n" not in str(err.value)
    write_events(tmp_path / "f.rosbag2", _events(100), 346, 260)
    db = next(p for p in (tmp_path / "f.rosbag2").iterdir() if p.suffix in (".db3", ".mcap"))
    db.write_bytes(db.read_bytes()[:100])
    with pytest.raises(InputFileError, match="cannot read the bag"):
        read_events(tmp_path / "f.rosbag2")
