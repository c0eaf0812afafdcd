"""Health: at `health_hz`, what the cable feed, the camera, the control, the link and the battery show,
judged by mission/failsafe.py's `evaluate` into a verdict for the state machine; the estimator's watchdog
and systemd's watchdog are kicked on the same tick, and once a second the health goes to the flight log and
systemd's status line."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Protocol

import numpy as np

from cableflight.daemon.cable_feed import CableFeed
from cableflight.daemon.flight import Flight
from cableflight.logs import get_logger
from cableflight.mission.failsafe import FailsafeLimits, Health, Tier, Verdict, evaluate
from cableflight.mission.states import FlightState, SafetyVerdict
from cableflight.runtime.sd_notify import Notifier
from cableflight.runtime.sources import EventSource

__all__ = ["ControlState", "HealthWatch"]

log = get_logger("cableflight.daemon")
HEALTH_LOG_PERIOD_S = 1.0


class ControlState(Protocol):
    """What the health reads of the control (daemon/control.py's Control)."""

    failures_in_row: int  # NMPC failures in a row as of the last step taken
    predicted_load_in_fence: bool  # the load along the NMPC's last plan


class HealthWatch:
    def __init__(self, flight: Flight, cable: CableFeed, source: EventSource, control: ControlState,
                 limits: FailsafeLimits, notifier: Notifier) -> None:
        self.flight, self.cable, self.source, self.control = flight, cable, source, control
        self.limits, self.notifier = limits, notifier
        self.verdict = Verdict(Tier.NOMINAL, "starting")
        self._sent: tuple[Tier, FlightState] | None = None

    async def run(self) -> None:
        period = 1.0 / self.flight.config.daemon.health_hz
        next_log = 0.0
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            self.cable.watch_worker(now)
            health = self.check(now)
            self.notifier.watchdog()
            if now >= next_log:
                next_log = now + HEALTH_LOG_PERIOD_S
                self._log(health)

    def check(self, now: float) -> Health:
        health = self.health(now)
        self._deliver(evaluate(health, self.limits))
        return health

    def health(self, now: float) -> Health:
        view, ap = self.cable.view, self.flight.ap
        # Before the first message there is no link to lose (IDLE handles that); after it, silence counts.
        last = ap.link.last_autopilot_s
        silent = now - last if math.isfinite(last) else 0.0
        return Health(
            estimate_age_s=now - view.latest_s, estimate_quality=view.quality(),
            cable_angle_rad=view.sustained_angle(now),
            camera_ok=self.source.healthy(), estimator_ok=self.cable.worker_ok(),
            nmpc_failures_in_row=self.control.failures_in_row,
            autopilot_silent_s=silent,
            battery_pct=ap.telemetry.battery_remaining_pct,
            predicted_load_in_fence=self.control.predicted_load_in_fence)

    def _deliver(self, verdict: Verdict) -> None:
        """Each new tier is logged; the state machine hears a verdict again when its state has changed."""
        key = (verdict.tier, self.flight.state)
        if verdict.tier != self.verdict.tier:
            log.info("verdict", tier=verdict.tier.name, reason=verdict.reason)
            self.flight.log.write("verdict", tier=verdict.tier.name, reason=verdict.reason)
        self.verdict = verdict
        if key != self._sent:
            self._sent = key
            self.flight.apply(SafetyVerdict(verdict))

    def _log(self, health: Health) -> None:
        worker, intake, sender = self.cable.worker, self.cable.intake, self.flight.ap.sender
        stats = worker.stats()
        e2e = list(sender.end_to_end_s)[-100:]
        state = self.flight.state.value
        fields = {"state": state, "tier": self.verdict.tier.name, "reason": self.verdict.reason,
                  "events": intake.events, "events_dropped": stats.events_dropped + intake.dropped,
                  "events_skipped": stats.events_skipped,
                  "estimates": stats.updates, "results_dropped": stats.results_dropped,
                  "worker_restarts": stats.restarts, "source": self.source.describe(),
                  "estimate_age_ms": 1000 * health.estimate_age_s if math.isfinite(health.estimate_age_s) else None,
                  "quality": health.estimate_quality, "sent": sender.sent,
                  "e2e_p50_ms": 1000 * float(np.median(e2e)) if e2e else None}
        self.flight.log.write("health", **fields)
        self.notifier.status(f"{state.upper()}: {self.verdict.reason}")
