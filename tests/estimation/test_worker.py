"""The estimator in its own process gives what the offline estimator gives, and survives being killed."""

from __future__ import annotations

import time

import numpy as np

from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.offline import estimate_recording
from cableflight.estimation.worker import EstimatorWorker, TimedEstimate
from cableflight.sim.scenes import SimulatedScene


def _feed(worker: EstimatorWorker, scene: SimulatedScene, until_s: float, chunk_us: int = 5000) -> list[TimedEstimate]:
    """Send attitude and events as a camera would (a chunk every 5 ms of event time), collect estimates."""
    events, got = scene.events, []
    stop_us = int(until_s * 1e6)
    for t0 in range(0, stop_us, chunk_us):
        lo, hi = np.searchsorted(events["t"], [t0, t0 + chunk_us])
        for k in np.flatnonzero((scene.t_us >= t0) & (scene.t_us < t0 + chunk_us)):
            worker.send_attitude(int(scene.t_us[k]), *scene.attitude[k])
        worker.write_events(events[lo:hi])
        got += worker.estimates()
    deadline = time.monotonic() + 30
    expected = stop_us // worker_period(worker) - 2
    while len(got) < expected and time.monotonic() < deadline:
        time.sleep(0.01)
        got += worker.estimates()
    return got


def worker_period(worker: EstimatorWorker) -> int:
    return round(worker.config.estimator.update_period_ms * 1000)


def test_worker_estimates_equal_the_offline_ones(indoor_scene: SimulatedScene) -> None:
    # Fed faster than real time: without max_backlog_us the worker works through every update.
    worker = EstimatorWorker(indoor_scene.config, ring_capacity=1 << 20, max_backlog_us=None)
    worker.start()
    try:
        got = _feed(worker, indoor_scene, 2.0)
    finally:
        worker.close()
    track = AttitudeTrack.from_samples(indoor_scene.t_us, *indoor_scene.attitude.T)
    offline = estimate_recording(indoor_scene.events[indoor_scene.events["t"] < 2_000_000], indoor_scene.config,
                                 track)
    t = np.array([g.estimate.t_us for g in got])
    assert len(got) > 300 and np.all(np.diff(t) == worker_period(worker))
    rows = np.searchsorted(offline.t_us, t)
    np.testing.assert_array_equal(offline.t_us[rows], t)
    np.testing.assert_allclose([g.estimate.phi_L for g in got], offline.phi_L[rows], atol=1e-9, equal_nan=True)
    np.testing.assert_allclose([g.estimate.theta_L for g in got], offline.theta_L[rows], atol=1e-9, equal_nan=True)
    assert all(g.newest_event_t_us <= g.estimate.t_us for g in got)  # nothing from the future


def test_a_killed_worker_is_seen_and_restarted(indoor_scene: SimulatedScene) -> None:
    worker = EstimatorWorker(indoor_scene.config, ring_capacity=1 << 20, max_backlog_us=None)
    worker.start()
    try:
        _feed(worker, indoor_scene, 0.5)
        worker._process.kill()  # a crash, as the OS would deliver it
        worker._process.join(5)
        assert not worker.alive
        worker.start()
        assert worker.alive and worker.stats().restarts == 1
        events = indoor_scene.events
        later = events[(events["t"] >= 600_000) & (events["t"] < 1_200_000)]
        for chunk in np.array_split(later, 60):
            worker.write_events(chunk)
        deadline, got = time.monotonic() + 30, []
        while len(got) < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
            got += worker.estimates()
        assert len(got) >= 50 and worker.stats().heartbeat_age_s < 1.0
    finally:
        worker.close()


def test_a_burst_beyond_the_ring_drops_the_oldest_and_says_so(indoor_scene: SimulatedScene) -> None:
    worker = EstimatorWorker(indoor_scene.config, ring_capacity=1000)
    try:
        lost = worker.write_events(indoor_scene.events[:5000])  # not started: nobody reads
        assert lost == 4000 and worker.stats().events_dropped == 4000
    finally:
        worker.close()


def test_a_worker_far_behind_jumps_to_the_newest_update_and_says_so(indoor_scene: SimulatedScene) -> None:
    worker = EstimatorWorker(indoor_scene.config, ring_capacity=1 << 20)
    worker.start()
    try:
        events = indoor_scene.events
        worker.write_events(events[events["t"] < 1_000_000])  # a second of events at once: a backlog
        deadline, got = time.monotonic() + 30, []
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
            got += worker.estimates()
        newest = int(events["t"][events["t"] < 1_000_000][-1])
        assert got and newest - got[0].estimate.t_us <= 10_000  # not 200 estimates of the past first
        assert worker.stats().events_skipped > 0
        later = events[(events["t"] >= 1_000_000) & (events["t"] < 1_200_000)]
        for chunk in np.array_split(later, 40):  # then at the camera's pace: every update again
            worker.write_events(chunk)
            time.sleep(0.005)
        while len(got) < 30 and time.monotonic() < deadline:
            time.sleep(0.01)
            got += worker.estimates()
        t = np.array([g.estimate.t_us for g in got[1:]])
        assert len(t) >= 30 and np.all(np.diff(t) == worker_period(worker))
    finally:
        worker.close()


def test_estimates_nobody_reads_are_dropped_and_counted_and_the_worker_goes_on(indoor_scene: SimulatedScene) -> None:
    # The daemon's loop stalled: the estimates' pipe fills, and the worker must drop, not block on it.
    worker = EstimatorWorker(indoor_scene.config, ring_capacity=1 << 21, max_backlog_us=None)
    worker.start()
    try:
        worker.write_events(indoor_scene.events)  # the whole scene at once: far more estimates than fit the pipe
        deadline = time.monotonic() + 60
        while worker.stats().results_dropped == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        stats = worker.stats()
        assert stats.results_dropped > 0 and stats.heartbeat_age_s < 1.0  # dropping, and still beating
        got = worker.estimates(max_items=100_000)
        assert got and len(got) + stats.results_dropped <= worker.stats().updates  # none counted twice
        t = [g.estimate.t_us for g in got]
        assert t == sorted(t)  # what did go through is whole and in order
    finally:
        worker.close()
