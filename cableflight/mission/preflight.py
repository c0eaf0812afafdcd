"""Preflight: may this flight start? Pure: a snapshot of what the daemon knows in, the problems out.

Audited: the autopilot's parameters that decide what happens when the daemon stops talking (GUID_TIMEOUT
levels the vehicle; GUID_OPTIONS must agree with how the thrust field is read; a throttle failsafe and a
fence should be on), the camera streaming, the estimator running for a while (on the ground
the load lies there: the launch waits for a valid estimate in the air), the vehicle's position
estimate and battery, and the mission inside the fence. Only problems block; warnings are logged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cableflight.mavlink.ardupilot import GUID_OPTIONS_THRUST_AS_THRUST

__all__ = ["PreflightReport", "PreflightSnapshot", "check"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PreflightSnapshot:
    params: dict[str, float]  # as read from the autopilot (missing: not read)
    camera_event_age_s: float  # since the newest event arrived
    estimator_running_for_s: float  # estimates arriving without a break for this long
    ekf_position_ok: bool
    battery_pct: int  # -1: unknown
    references_m: FloatArray  # the mission's points, ENU from the autopilot's home; (0, 3): no mission
    references_in_fence: bool  # against the mission file's own fence (True without one)
    max_guid_timeout_s: float = 3.0
    estimator_ready_s: float = 1.0
    return_below_pct: int = 25


@dataclass(frozen=True, slots=True)
class PreflightReport:
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.problems

    @property
    def reason(self) -> str:
        return "; ".join(self.problems) if self.problems else "passed"


def check(s: PreflightSnapshot) -> PreflightReport:
    report = PreflightReport()
    _params(s, report)
    if not s.camera_event_age_s < 0.5:
        report.problems.append("camera not streaming" if math.isinf(s.camera_event_age_s)
                               else f"no events for {s.camera_event_age_s:.1f} s")
    if s.estimator_running_for_s < s.estimator_ready_s:
        report.problems.append(f"estimator running for {s.estimator_running_for_s:.1f} s of {s.estimator_ready_s:g} s")
    if not s.ekf_position_ok:
        report.problems.append("no position estimate (EKF)")
    if 0 <= s.battery_pct < s.return_below_pct:
        report.problems.append(f"battery at {s.battery_pct} %")
    _mission(s, report)
    return report


def _params(s: PreflightSnapshot, report: PreflightReport) -> None:
    p = s.params
    missing = [name for name in ("GUID_TIMEOUT", "GUID_OPTIONS", "FS_THR_ENABLE", "FENCE_ENABLE") if name not in p]
    if missing:
        report.problems.append(f"parameters not read: {', '.join(missing)}")
        return
    if not 0 < p["GUID_TIMEOUT"] <= s.max_guid_timeout_s:
        report.problems.append(f"GUID_TIMEOUT is {p['GUID_TIMEOUT']:g} s (want 0 < it <= {s.max_guid_timeout_s:g} s:"
                               " the vehicle levels that soon after the daemon stops)")
    options = int(p["GUID_OPTIONS"])
    if options & GUID_OPTIONS_THRUST_AS_THRUST:
        # The vehicle would read the climb rate the NMPC commands as raw thrust (a climb of 0.4 m/s as 40 %).
        report.problems.append(f"GUID_OPTIONS is {options}: bit 3 reads the thrust field as thrust, but the daemon "
                               f"commands a climb rate; set GUID_OPTIONS = {options & ~GUID_OPTIONS_THRUST_AS_THRUST}")
    if p["FS_THR_ENABLE"] == 0:
        report.warnings.append("FS_THR_ENABLE is 0: no radio failsafe")
    if p["FENCE_ENABLE"] == 0:
        report.warnings.append("FENCE_ENABLE is 0: the autopilot keeps no fence of its own")


def _mission(s: PreflightSnapshot, report: PreflightReport) -> None:
    refs = s.references_m
    if len(refs) == 0:
        report.warnings.append("no mission: the daemon holds where it is started")
        return
    if not s.references_in_fence:
        report.problems.append("a mission point lies outside the mission's geofence")
    p = s.params
    if p.get("FENCE_ENABLE", 0) and "FENCE_ALT_MAX" in p and float(np.max(refs[:, 2])) > p["FENCE_ALT_MAX"]:
        report.problems.append(f"a mission point is above FENCE_ALT_MAX ({p['FENCE_ALT_MAX']:g} m)")
    if p.get("FENCE_ENABLE", 0) and "FENCE_RADIUS" in p:
        reach = float(np.max(np.hypot(refs[:, 0], refs[:, 1])))
        if reach > p["FENCE_RADIUS"]:
            report.problems.append(f"a mission point is {reach:.0f} m from home, beyond FENCE_RADIUS")
