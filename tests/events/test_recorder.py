"""The recorder: rotated AEDAT 4.0 files that read back as what the camera delivered, with attitude CSVs."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cableflight.cli import main
from cableflight.commands import record_from_camera
from cableflight.events.davis import DavisCamera, find_davis
from cableflight.events.davis_words import encode_events
from cableflight.events.formats import read_events
from cableflight.events.recorder import Recorder
from cableflight.events.types import EVENT_DTYPE
from cableflight.tables import read_table
from tests.fakes.davis_usb import FakeDavis, FakeDavisBackend


def _events(n: int, start: int = 0) -> np.ndarray:
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = start + np.arange(n, dtype=np.int64) * 2
    e["x"], e["y"], e["p"] = np.arange(n) % 346, np.arange(n) % 260, np.arange(n) % 2
    return e


def test_rotation_and_attitude(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, 346, 260, max_bytes=200_000)
    all_events = []
    for k in range(20):
        batch = _events(10_000, k * 20_000)
        rec.events(batch)
        rec.attitude(int(batch["t"][0]), 0.01 * k, -0.02, 1.5)
        all_events.append(batch)
    rec.close()
    assert len(rec.files) > 2
    back = np.concatenate([read_events(f).events for f in rec.files])
    np.testing.assert_array_equal(back, np.concatenate(all_events))
    csvs = sorted(tmp_path.glob("*.attitude.csv"))
    table = read_table(csvs[0], ("t_s", "roll_rad", "pitch_rad", "yaw_rad"))
    assert table["yaw_rad"][0] == pytest.approx(1.5)


def test_recording_from_the_fake_camera(tmp_path: Path) -> None:
    device = FakeDavis(serial="00000104")
    camera = DavisCamera(find_davis(backend=FakeDavisBackend(device)), sleep=lambda _s: None)
    events = _events(30_000)

    def plug_in_data() -> None:
        time.sleep(0.1)
        raw = encode_events(events)
        for pos in range(0, len(raw), 8192):
            device.feed(raw[pos : pos + 8192])

    feeder = threading.Thread(target=plug_in_data)
    feeder.start()
    files, count = record_from_camera(camera, tmp_path / "rec", 1.0)
    feeder.join()
    assert count == 30_000
    np.testing.assert_array_equal(np.concatenate([read_events(f).events for f in files]), events)
    assert "DAVIS346_00000104" in files[0].read_bytes()[:2000].decode("latin-1")


def test_record_without_a_camera_is_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["record", "--duration", "1", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("cableflight: error:") and ("DAVIS" in err or "libusb" in err) and "\n" not in err


def test_a_second_start_never_overwrites_and_old_recordings_go_past_the_budget(tmp_path: Path) -> None:
    first = Recorder(tmp_path, 346, 260)
    first.events(_events(5_000))
    first.close()
    second = Recorder(tmp_path, 346, 260)  # the same second: the same stamp
    second.events(_events(5_000, 1_000_000))
    second.close()
    assert first.files[0] != second.files[0]
    np.testing.assert_array_equal(read_events(first.files[0]).events, _events(5_000))  # intact
    rec = Recorder(tmp_path / "budget", 346, 260, max_bytes=50_000, keep_bytes=120_000)
    for k in range(30):
        rec.events(_events(10_000, k * 20_000))
    rec.close()
    kept = sorted((tmp_path / "budget").glob("rec-*.aedat4"))
    total = sum(f.stat().st_size for f in (tmp_path / "budget").glob("rec-*"))
    assert len(kept) < len(rec.files) and rec.files[-1] in kept  # the oldest went, never the newest
    assert total <= 120_000 + 2 * 60_000  # the budget, give or take the file being written


def test_a_disk_that_refuses_writes_stops_the_recording_not_the_flight(tmp_path: Path) -> None:
    """The recording's descriptor on /dev/full (the kernel's ENOSPC, as a full disk): no error reaches the
    event intake, the events are counted as lost, and a second later a new pair of files takes the rest."""
    now = [0.0]
    rec = Recorder(tmp_path, 346, 260, clock=lambda: now[0])
    rec.events(_events(1000))
    full = os.open("/dev/full", os.O_WRONLY)
    assert rec._events_fh is not None
    os.dup2(full, rec._events_fh.fileno())
    os.close(full)
    rec.events(_events(1000, 10_000))  # refused
    rec.events(_events(1000, 20_000))  # still refused: no new file before the retry
    rec.attitude(20_000, 0.0, 0.0, 0.0)
    assert rec.lost_events == 2000 and len(rec.files) == 1
    now[0] += 1.5
    rec.events(_events(1000, 30_000))
    rec.close()
    assert rec.lost_events == 2000 and len(rec.files) == 2
    resumed = read_events(rec.files[1]).events
    assert len(resumed) == 1000 and int(resumed["t"][0]) == 30_000
