"""Preflight as the daemon runs it: while CONNECTED or READY, read the parameters the commands depend on,
gather what the vehicle, the camera, the estimator and the mission show, and let mission/preflight.py's
`check` decide; the verdict goes to the state machine (and, with --auto-start, the start)."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from cableflight.daemon.cable_feed import CableView
from cableflight.daemon.flight import Flight
from cableflight.daemon.route import Route
from cableflight.logs import get_logger
from cableflight.mavlink.commands import CommandError
from cableflight.mission.failsafe import FailsafeLimits
from cableflight.mission.preflight import GCS_SYSID_PARAMS, REQUIRED_PARAMS, PreflightSnapshot, check
from cableflight.mission.states import FlightState, OperatorStart, PreflightResult
from cableflight.runtime.sources import EventIntake

__all__ = ["AUDITED_PARAMS", "Preflight"]

log = get_logger("cableflight.daemon")
PREFLIGHT_PERIOD_S = 0.5
AUDITED_PARAMS = (*REQUIRED_PARAMS, "FENCE_ALT_MAX", "FENCE_RADIUS")


class Preflight:
    def __init__(self, flight: Flight, route: Route, cable: CableView, intake: EventIntake, limits: FailsafeLimits,
                 auto_start: bool) -> None:
        self.flight, self.route, self.cable, self.intake, self.limits = flight, route, cable, intake, limits
        self.auto_start = auto_start
        self.reason = "not run"
        self.passed = False
        self.params: dict[str, float] = {}
        self._gcs_sysid_absent = False

    def reset(self) -> None:
        """A new preflight: the parameters are read again (someone may have changed them since)."""
        self.passed, self.reason = False, "pending"
        self.params.clear()
        self._gcs_sysid_absent = False

    async def run(self) -> None:
        while True:
            await asyncio.sleep(PREFLIGHT_PERIOD_S)
            ap = self.flight.ap
            if self.flight.state not in (FlightState.CONNECTED, FlightState.READY) or not ap.configured.is_set():
                continue
            try:
                for name in AUDITED_PARAMS:
                    if name not in self.params:
                        self.params[name] = await ap.commander.get_param(name)
                await self._gcs_sysid()
            except CommandError as exc:
                self._result(False, f"parameters: {exc}", [])
                continue
            report = check(self.snapshot())
            self._result(report.passed, report.reason, report.warnings)

    async def _gcs_sysid(self) -> None:
        if any(name in self.params for name in GCS_SYSID_PARAMS) or self._gcs_sysid_absent:
            return
        for name in GCS_SYSID_PARAMS:  # the one the firmware lacks goes unanswered: asked once, not retried
            try:
                self.params[name] = await self.flight.ap.commander.get_param(name, tries=1)
                return
            except CommandError:
                continue
        self._gcs_sysid_absent = True  # neither: a firmware without a GCS failsafe to audit

    def snapshot(self) -> PreflightSnapshot:
        ap, d = self.flight.ap, self.flight.config.daemon
        tm, heartbeat = ap.telemetry, ap.link.autopilot_heartbeat
        refs = self.route.references()
        in_fence = refs is None or self.route.in_fence(refs)
        # On the ground the load lies there: the estimator must run, not yet see a hanging cable.
        return PreflightSnapshot(
            params=dict(self.params), camera_event_age_s=self.intake.event_age_s(),
            estimator_running_for_s=self.cable.running_for_s(time.monotonic()), ekf_position_ok=tm.ekf_position_ok,
            battery_pct=tm.battery_remaining_pct,
            references_m=(refs - self.route.offset()) if refs is not None else np.zeros((0, 3)),
            references_in_fence=in_fence, max_tilt_rad=self.flight.config.nmpc.max_tilt_rad,
            vehicle_type=None if heartbeat is None else int(heartbeat.type),
            max_guid_timeout_s=d.max_guid_timeout_s, estimator_ready_s=d.estimator_ready_s,
            return_below_pct=self.limits.return_below_pct, own_system_id=ap.link.source_system)

    def _result(self, passed: bool, reason: str, warnings: list[str]) -> None:
        if passed != self.passed or reason != self.reason:
            log.info("preflight", passed=passed, reason=reason, warnings=warnings)
            self.flight.log.write("preflight", passed=passed, reason=reason, warnings=warnings)
        self.passed, self.reason = passed, reason
        self.flight.apply(PreflightResult(passed, reason))
        if passed and self.auto_start and self.flight.state is FlightState.READY:
            log.info("auto_start")
            self.flight.apply(OperatorStart())
