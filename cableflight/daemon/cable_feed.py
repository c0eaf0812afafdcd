"""The cable feed: estimates in from the estimator process, the vehicle's attitude out to it, its watchdog.

The control takes the newest valid estimate from `fresh`; the failsafes read `view` (age, detection quality,
the sustained swing angle); preflight reads how long estimates have been arriving. A worker whose heartbeat
stops, or that dies, is restarted with capped backoff.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from cableflight.estimation.worker import EstimatorWorker, TimedEstimate
from cableflight.flightlog import FlightLog
from cableflight.logs import get_logger
from cableflight.mavlink.telemetry import Telemetry
from cableflight.runtime.sources import EventIntake, EventSource
from cableflight.runtime.supervise import Mailbox, RestartPolicy

__all__ = ["CableFeed", "CableView"]

log = get_logger("cableflight.daemon")
ESTIMATE_WAIT_S = 0.05  # without an estimate, the collector looks for a restarted worker's new pipe this often
SWING_HOLD_S = 0.1
UNBROKEN_S = 0.1  # estimates closer than this in time are one unbroken run
WORKER_STALL_S = 2.0  # the worker's heartbeat older than this: hung, restart it
WORKER_STARTING_S = 10.0  # a spawned process takes seconds to import on a Jetson: not hung yet


@dataclass
class CableView:
    """The estimator's output as the control and the failsafes see it."""

    latest: TimedEstimate | None = None
    latest_s: float = -math.inf  # when the newest valid estimate arrived
    valid_since_s: float = math.inf
    any_s: float = -math.inf  # when the newest estimate of any kind arrived
    updating_since_s: float = math.inf  # estimates arriving without a break since then
    detected: deque[bool] = field(default_factory=lambda: deque(maxlen=20))
    angles: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=64))  # (arrival s, rad)

    def sustained_angle(self, now: float, hold_s: float = SWING_HOLD_S) -> float:
        """The cable angle it has kept for `hold_s` (the smallest in that time): one estimate's spike is
        not a swing, a swing past the limit lasts a good part of a period."""
        recent = [a for t, a in self.angles if now - t <= hold_s]
        return min(recent) if recent else 0.0

    def quality(self) -> float:
        return sum(self.detected) / len(self.detected) if self.detected else 0.0

    def take(self, te: TimedEstimate, now: float) -> bool:
        """Count one estimate in; True when it is valid and finite (the control may use it)."""
        e = te.estimate
        self.detected.append(e.detected)
        if now - self.any_s > UNBROKEN_S:
            self.updating_since_s = now
        self.any_s = now
        if not (e.valid and all(math.isfinite(v) for v in (e.phi_L, e.theta_L, e.phi_L_dot, e.theta_L_dot))):
            self.valid_since_s = math.inf
            return False
        if now - self.latest_s > UNBROKEN_S:
            self.valid_since_s = now
        self.latest, self.latest_s = te, now
        self.angles.append((now, math.hypot(e.phi_L, e.theta_L)))
        return True

    def running_for_s(self, now: float) -> float:
        """How long estimates have been arriving without a break (0 if none lately)."""
        return max(now - self.updating_since_s, 0.0) if now - self.any_s < UNBROKEN_S else 0.0


class CableFeed:
    def __init__(self, worker: EstimatorWorker, intake: EventIntake, source: EventSource, flightlog: FlightLog,
                 quality_window: int) -> None:
        self.worker, self.intake, self.source, self.flightlog = worker, intake, source, flightlog
        self.view = CableView(detected=deque(maxlen=quality_window))
        self.fresh: Mailbox[TimedEstimate] = Mailbox()
        self._policy = RestartPolicy()
        self._restart_at: float | None = None
        self._started_s = 0.0

    def start(self) -> None:
        self.worker.start()
        self._started_s = time.monotonic()

    def close(self) -> None:
        self.worker.close()

    # ----------------------------------------------------------------- the attitude out
    def on_telemetry(self, msg: Any, tm: Telemetry) -> None:
        """The vehicle's attitude, on the events' clock, to the estimator (and the recorder)."""
        if msg.get_type() != "ATTITUDE":
            return
        t_us = self.source.event_time_us(msg.time_boot_ms / 1000.0)
        if t_us is None:
            return
        att = tm.attitude_rad
        self.worker.send_attitude(t_us, *att)
        if self.intake.recorder is not None:
            self.intake.recorder.attitude(t_us, *att)

    # ----------------------------------------------------------------- the estimates in
    async def run(self) -> None:
        # The loop's selector watches the worker's pipe, so an estimate wakes the loop once, and nothing else
        # does: polling every millisecond took the GIL from the solver thread 1000 times a second mid-step.
        loop, readable = asyncio.get_running_loop(), asyncio.Event()
        watched: int | None = None
        generation = None  # the worker's restarts when the pipe was watched: a restart's new pipe may reuse the fd
        try:
            while True:
                if (self.worker.restarts, self.worker.results_fd) != (generation, watched):
                    if watched is not None:
                        loop.remove_reader(watched)
                    generation, watched = self.worker.restarts, self.worker.results_fd
                    if watched is not None:
                        loop.add_reader(watched, readable.set)
                with contextlib.suppress(TimeoutError):  # a restart brings a new pipe: look again now and then
                    async with asyncio.timeout(ESTIMATE_WAIT_S):
                        await readable.wait()
                readable.clear()
                now = time.monotonic()
                for te in self.worker.estimates():
                    self.take(te, now)
        finally:
            if watched is not None:
                loop.remove_reader(watched)

    def take(self, te: TimedEstimate, now: float) -> None:
        if self.view.take(te, now):
            self.fresh.put(te)
        e = te.estimate
        self.flightlog.write("estimate", t_us=e.t_us, phi=e.phi_L, theta=e.theta_L, phi_dot=e.phi_L_dot,
                             theta_dot=e.theta_L_dot, valid=e.valid, detected=e.detected,
                             newest_event_us=te.newest_event_t_us)

    # ----------------------------------------------------------------- the worker's watchdog
    def worker_ok(self) -> bool:
        return self.worker.alive and self.worker.stats().heartbeat_age_s < WORKER_STALL_S

    def watch_worker(self, now: float) -> None:
        if self.worker_ok() or (now - self._started_s < WORKER_STARTING_S and self.worker.alive):
            return  # healthy, or still importing
        if self._restart_at is None:
            delay = self._policy.after_run(now - self._started_s)
            log.error("estimator_worker_down", alive=self.worker.alive, restart_in_s=delay)
            self.flightlog.write("estimator_down", alive=self.worker.alive, restart_in_s=delay)
            self._restart_at = now + (delay if delay is not None else math.inf)
        if now >= self._restart_at:
            self.worker.start()
            self._started_s, self._restart_at = now, None
            self.view.valid_since_s = math.inf
            log.info("estimator_worker_restarted", restarts=self.worker.restarts)
