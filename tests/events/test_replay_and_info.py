"""Replay paced as live (speed, offset), the recording summary, and `events info` / `events convert`."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

from cableflight.cli import main
from cableflight.events.formats import read_events, write_events
from cableflight.events.replay import ReplaySource
from cableflight.events.summary import summarise
from cableflight.events.types import EVENT_DTYPE, Recording


def _events(seconds: float, rate: float) -> np.ndarray:
    n = int(seconds * rate)
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = np.linspace(0, seconds * 1e6, n, endpoint=False).astype(np.int64)
    e["x"], e["y"], e["p"] = np.arange(n) % 346, np.arange(n) % 260, np.arange(n) % 4 == 0
    return e


@pytest.mark.parametrize(("speed", "offset_s", "expected_wall_s"), [(1.0, 0.0, 0.6), (4.0, 0.0, 0.15),
                                                                     (1.0, 0.3, 0.3)])
def test_replay_is_paced_by_the_recordings_clock(speed: float, offset_s: float, expected_wall_s: float) -> None:
    events = _events(0.6, 50_000)
    got: list[np.ndarray] = []

    async def body() -> float:
        source = ReplaySource(events, lambda batch, _: got.append(batch), speed=speed, start_offset_s=offset_s)
        started = time.monotonic()
        await source.run()
        return time.monotonic() - started

    wall = asyncio.run(body())
    assert wall == pytest.approx(expected_wall_s, abs=0.08)
    delivered = np.concatenate(got)
    np.testing.assert_array_equal(delivered, events[events["t"] >= offset_s * 1e6])


def test_summary_of_a_recording() -> None:
    s = summarise(Recording(_events(2.0, 100_000), 346, 260, "npz"))
    assert s.events == 200_000 and s.duration_s == pytest.approx(2.0, abs=1e-4)
    assert s.mean_rate_ev_s == pytest.approx(100_000, rel=1e-3) and s.peak_rate_ev_s == pytest.approx(100_000, rel=0.01)
    assert s.on_fraction == pytest.approx(0.25)


def test_events_info_and_convert_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "e.npz"
    write_events(src, _events(0.5, 20_000), 346, 260)
    assert main(["events", "info", str(src)]) == 0
    out = capsys.readouterr().out
    assert "events       10,000" in out and "346x260" in out and "25.0 % ON" in out
    assert main(["events", "convert", str(src), str(tmp_path / "e.txt")]) == 0
    np.testing.assert_array_equal(read_events(tmp_path / "e.txt").events, read_events(src).events)
    assert main(["events", "info", str(tmp_path / "missing.h5")]) == 1
    assert "missing.h5" in capsys.readouterr().err


def test_events_view_draws_the_stages(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      indoor_scene: object) -> None:
    from cableflight.sim.scenes import SimulatedScene

    scene = indoor_scene
    assert isinstance(scene, SimulatedScene)
    src = tmp_path / "e.npz"
    write_events(src, scene.events, 346, 260)
    out = tmp_path / "view.png"
    assert main(["events", "view", str(src), "--at", "1.0", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "largest cluster" in printed and out.stat().st_size > 20_000
    assert main(["events", "view", str(src), "--at", "99", "--out", str(out)]) == 1
    assert "past the recording's end" in capsys.readouterr().err


def test_a_looped_replay_starts_over_with_its_time_running_on() -> None:
    """replay_loop: the recording again and again, each lap shifted by its span and a batch, so the stream's
    time never goes back (the estimator's window would refuse it) and each lap is the file itself."""
    events = _events(0.05, 20_000)
    got: list[np.ndarray] = []
    completes: list[int] = []

    async def body() -> ReplaySource:
        def take(batch: np.ndarray, complete_through_us: int) -> None:
            # Each batch says the stream is complete up to its edge: nothing later arrives at or before it.
            assert all(len(b) == 0 or int(b["t"][-1]) <= complete for b, complete in zip(got, completes, strict=True))
            assert len(batch) == 0 or int(batch["t"][0]) > (completes[-1] if completes else -1)
            got.append(batch)
            completes.append(complete_through_us)

        source = ReplaySource(events, take, speed=10.0, loop=True)
        task = asyncio.create_task(source.run())
        while source.laps < 3:
            await asyncio.sleep(0.001)
        task.cancel()
        return source

    source = asyncio.run(body())
    stream = np.concatenate(got)
    assert np.all(np.diff(stream["t"]) >= 0) and not source.done.is_set()
    lap_us = int(events["t"][-1] - events["t"][0]) + source.batch_us
    for k in range(3):
        lap = stream[k * len(events) : (k + 1) * len(events)]
        np.testing.assert_array_equal(lap["t"] - k * lap_us, events["t"])
        np.testing.assert_array_equal(lap[["x", "y", "p"]], events[["x", "y", "p"]])
