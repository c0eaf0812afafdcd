"""The estimator in its own process: events in through the shared-memory ring, estimates out.

The daemon's event loop must never wait on the estimator, and the estimator must never wait on the GIL
the control loop holds: so it runs in a separate process, forked from a fork server (not from the daemon,
which has threads) that has imported the estimator already: a fresh interpreter spends 2-4 s importing
numpy, scipy and the estimator on a busy core, which a restarted worker would leave the flight without
swing feedback for, and past `hold_after_s` in HOLD.
Events cross by `EventRing` (no pickling of event data); attitude samples (tens per second) by a small
bounded queue; estimates (one per update, with the newest event time behind each) by a pipe the worker
writes itself and the daemon's event loop watches, so an estimate wakes the loop once (a queue's feeder
thread and a reader thread were two wake-ups more, 0.1-0.5 ms each on a busy core). Each estimate is one
write under PIPE_BUF, which the worker makes only when the pipe has room for it, so it is atomic and never
blocks; a full pipe or queue drops and counts, so a stalled side never blocks the other. An update at t is
run once the stream is complete through t (an event newer than t has arrived, or the source said so), so
every event up to t is in it, as in the offline `estimate_recording`.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import queue
import select
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from cableflight.config import Config
from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.pipeline import CableEstimate, CableEstimator
from cableflight.events.ring import EventRing, RingHandle
from cableflight.events.types import EVENT_DTYPE, EventArray, concat_events
from cableflight.parent_watch import parent_alive

__all__ = ["EstimatorWorker", "TimedEstimate", "WorkerStats"]

ATTITUDE_QUEUE = 512
ATTITUDE_HISTORY = 2000  # samples kept: 20 s at 100 Hz, far more than the Bezier's 0.5 s look-back
MAX_IDLE_S = 0.005  # the longest wait for events: the heartbeat and the stop flag are seen this often
# Further behind than this (ten updates: a start-up backlog, a burst, a stall) the worker jumps to the newest
# update: an estimate of the past is of no use to the controller, and working through the backlog would keep
# every later estimate late too.
MAX_BACKLOG_US = 50_000
_UPDATES, _RESULTS_DROPPED, _HEARTBEAT_NS, _SKIPPED = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class TimedEstimate:
    """An estimate and the newest event time (us) that went into it: the age of what the NMPC sees."""

    estimate: CableEstimate
    newest_event_t_us: int


@dataclass(frozen=True, slots=True)
class WorkerStats:
    updates: int
    results_dropped: int
    events_dropped: int
    attitude_dropped: int
    heartbeat_age_s: float
    restarts: int
    events_skipped: int = 0  # events the worker passed over to catch up (MAX_BACKLOG_US)


@dataclass(frozen=True, slots=True)
class _Channels:
    ring: RingHandle
    attitude: Any
    results: Any  # the writing end of the estimates' pipe
    stop: Any
    counters: Any


def _run(config: Config, channels: _Channels, max_backlog_us: int | None, daemon_pid: int) -> None:
    """The worker process's body."""
    ring = EventRing.attach(channels.ring)
    estimator = CableEstimator(config)
    period = estimator.update_period_us
    window_us = estimator.spec.window_us
    samples: deque[tuple[int, float, float, float]] = deque(maxlen=ATTITUDE_HISTORY)
    track = AttitudeTrack.level()
    pending: EventArray = np.empty(0, dtype=EVENT_DTYPE)
    next_update: int | None = None
    alive = parent_alive(daemon_pid)
    try:
        while alive() and not channels.stop.is_set():
            channels.counters[_HEARTBEAT_NS] = time.monotonic_ns()
            # Nothing to do until the stream is complete through the next update's time (or, before the
            # first update, has anything in it).
            ring.wait_complete(-1 if next_update is None else next_update, MAX_IDLE_S)
            # The attitude after the wait, just before the update: the samples that came while it slept
            # belong to the updates it wakes for.
            if _drain_attitude(channels.attitude, samples):
                t, r, p, y = (np.array(c) for c in zip(*samples, strict=True))
                track = AttitudeTrack.from_samples(t, r, p, y)
            complete = ring.complete_through()  # before reading: all it promises has been written
            new = ring.read() if ring.has_unread() else pending[:0]
            if complete is None or (len(new) == 0 and (next_update is None or complete < next_update)):
                continue
            pending = concat_events([pending, new]) if len(pending) else new
            if next_update is None:
                if len(pending) == 0:
                    continue  # complete through a time, but no events yet: the first update waits for one
                first = int(pending["t"][0])
                next_update = first - first % period + period
            if max_backlog_us is not None and complete - next_update > max_backlog_us:
                next_update = complete - complete % period
                cut = int(np.searchsorted(pending["t"], next_update - window_us))
                channels.counters[_SKIPPED] += cut
                pending = pending[cut:]
            while next_update <= complete:
                cut = int(np.searchsorted(pending["t"], next_update, side="right"))
                batch, pending = pending[:cut], pending[cut:]
                estimate = estimator.update(batch, next_update, track)
                newest_in = int(batch["t"][-1]) if len(batch) else next_update
                _offer(channels.results, TimedEstimate(estimate, newest_in), channels.counters)
                channels.counters[_UPDATES] += 1
                # A worker working through a backlog is alive: beat per update, not per pass (a file fed at
                # once, never skipped, is hundreds of updates in one pass, over a second on a busy core).
                channels.counters[_HEARTBEAT_NS] = time.monotonic_ns()
                next_update += period
    finally:
        ring.close()


def _drain_attitude(q: Any, samples: deque[tuple[int, float, float, float]]) -> bool:
    got = False
    while True:
        try:
            samples.append(q.get_nowait())
        except queue.Empty:
            return got
        got = True


def _offer(conn: Any, item: TimedEstimate, counters: Any) -> None:
    """Send the estimate if the pipe has room for it in one write (then it cannot block), else drop it."""
    data = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
    if len(data) + 4 > select.PIPE_BUF:
        raise ValueError(f"an estimate pickles to {len(data)} bytes, more than one atomic pipe write")
    _, writable, _ = select.select([], [conn.fileno()], [], 0)
    if writable:
        conn.send_bytes(data)
    else:
        counters[_RESULTS_DROPPED] += 1


class EstimatorWorker:
    """Parent side: start, feed, collect, watch and restart the estimator process."""

    def __init__(self, config: Config, ring_capacity: int = 1 << 22,
                 max_backlog_us: int | None = MAX_BACKLOG_US) -> None:
        """max_backlog_us None: never skip ahead (every update of a file fed faster than real time)."""
        self.config, self.max_backlog_us = config, max_backlog_us
        self._ctx = mp.get_context("forkserver")
        self._ctx.set_forkserver_preload([__name__])
        self.ring = EventRing.create(ring_capacity)
        self._process: Any = None
        self._channels: _Channels | None = None
        self._results: Any = None  # the reading end of the estimates' pipe
        self.restarts = -1
        self.attitude_dropped = 0

    def start(self) -> None:
        """Start (or restart, after a crash) the worker with a fresh estimator and queues."""
        self.stop()
        self.ring.renew()  # the old worker may have died holding the ring's lock
        counters = self._ctx.Array("q", 4, lock=False)
        counters[_HEARTBEAT_NS] = time.monotonic_ns()
        self._results, results_writer = self._ctx.Pipe(duplex=False)
        self._channels = _Channels(self.ring.handle, self._ctx.Queue(ATTITUDE_QUEUE), results_writer,
                                   self._ctx.Event(), counters)
        self._process = self._ctx.Process(target=_run, name="cable-estimator", daemon=True,
                                          args=(self.config, self._channels, self.max_backlog_us, os.getpid()))
        self._process.start()
        results_writer.close()  # the worker holds it now: when the worker dies, reading ends in EOF
        self.restarts += 1

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def write_events(self, events: EventArray, complete_through_us: int | None = None) -> int:
        """Hand events over (never blocks), and how far the stream is complete if the source knows
        (EventRing.write); returns how many old ones a full ring dropped."""
        return self.ring.write(events, complete_through_us)

    def send_attitude(self, t_us: int, roll: float, pitch: float, yaw: float) -> None:
        if self._channels is None:
            return
        try:
            self._channels.attitude.put_nowait((int(t_us), float(roll), float(pitch), float(yaw)))
        except (queue.Full, ValueError):  # full, or closed by a stop in progress
            self.attitude_dropped += 1

    @property
    def results_fd(self) -> int | None:
        """The estimates' pipe, to wait on (an event loop's add_reader); a new one after every restart."""
        return None if self._results is None or self._results.closed else int(self._results.fileno())

    def estimates(self, max_items: int = 1000) -> list[TimedEstimate]:
        """Everything the worker has produced since the last call (never blocks)."""
        out: list[TimedEstimate] = []
        conn = self._results
        try:
            while conn is not None and len(out) < max_items and conn.poll(0):
                out.append(conn.recv())
        except (EOFError, OSError):  # the worker is gone: its watchdog restarts it
            pass
        return out

    def stats(self) -> WorkerStats:
        c = self._channels.counters if self._channels is not None else [0, 0, time.monotonic_ns(), 0]
        return WorkerStats(int(c[_UPDATES]), int(c[_RESULTS_DROPPED]), self.ring.stats().dropped, self.attitude_dropped,
                           (time.monotonic_ns() - int(c[_HEARTBEAT_NS])) / 1e9, max(self.restarts, 0),
                           int(c[_SKIPPED]))

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the worker to stop, then make it."""
        if self._process is None:
            return
        if self._channels is not None:
            self._channels.stop.set()
        self._process.join(timeout_s)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout_s)
        if self._channels is not None:
            with contextlib.suppress(OSError, ValueError):
                self._channels.attitude.cancel_join_thread()
                self._channels.attitude.close()
        if self._results is not None:
            self._results.close()
        self._process = None

    def close(self) -> None:
        self.stop()
        self.ring.close()
