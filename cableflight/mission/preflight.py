"""Preflight: may this flight start? Pure: a snapshot of what the daemon knows in, the problems out.

Audited: the autopilot's parameters that decide what happens when the daemon stops talking (GUID_TIMEOUT
levels the vehicle; a throttle failsafe and a fence should be on) and those its commands depend on
(GUID_OPTIONS bit 3 would read the climb rate as thrust; WPNAV_SPEED_UP/DN scale the climb rate and at 0
leave none; an ANGLE_MAX under the NMPC's tilt box clips the attitudes it plans with; a vehicle that is
not a multirotor flies none of the NMPC's model; a GCS failsafe that watches the daemon's own system id
would never fire), the camera streaming, the estimator running for a while (on the ground
the load lies there: the launch waits for a valid estimate in the air), the vehicle's position
estimate and battery, and the mission inside the fence. Only problems block; warnings are logged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mavlink.ardupilot import GUID_OPTIONS_THRUST_AS_THRUST

__all__ = ["GCS_SYSID_PARAMS", "PreflightReport", "PreflightSnapshot", "check"]

FloatArray = npt.NDArray[np.float64]
REQUIRED_PARAMS = ("GUID_TIMEOUT", "GUID_OPTIONS", "FS_THR_ENABLE", "FENCE_ENABLE", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN",
                   "ANGLE_MAX", "FS_GCS_ENABLE")
# The ground station ArduCopter's GCS failsafe watches: SYSID_MYGCS up to 4.6, MAV_GCS_SYSID from 4.7 (a
# firmware has one of them).
GCS_SYSID_PARAMS = ("SYSID_MYGCS", "MAV_GCS_SYSID")
# MAV_TYPEs ArduCopter reports for multirotor frames (a traditional helicopter is MAV_TYPE_HELICOPTER, 4).
MULTIROTOR_TYPES = frozenset({mav.MAV_TYPE_QUADROTOR, mav.MAV_TYPE_COAXIAL, mav.MAV_TYPE_HEXAROTOR,
                              mav.MAV_TYPE_OCTOROTOR, mav.MAV_TYPE_TRICOPTER, mav.MAV_TYPE_DODECAROTOR,
                              mav.MAV_TYPE_DECAROTOR})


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
    max_tilt_rad: float = 0.35  # the NMPC's roll and pitch box ([nmpc] max_tilt_rad)
    vehicle_type: int | None = None  # MAV_TYPE of the autopilot's heartbeat (None: none seen yet)
    own_system_id: int = 1  # the system id the daemon's frames carry (the vehicle's own)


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
    if s.vehicle_type is not None and s.vehicle_type not in MULTIROTOR_TYPES:
        report.problems.append(f"the vehicle is MAV_TYPE {s.vehicle_type}, not a multirotor: the NMPC's model "
                               f"(Eq. 5) is a multirotor's attitude and thrust")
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
    missing = [name for name in REQUIRED_PARAMS if name not in p]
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
    for name in ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN"):
        if not p[name] > 0:
            report.problems.append(f"{name} is {p[name]:g} cm/s: GUIDED scales the commanded climb rate by it, so "
                                   f"the daemon could not climb or descend (set it > 0, default 250 / 150)")
    angle_max_deg, tilt_deg = p["ANGLE_MAX"] / 100.0, math.degrees(s.max_tilt_rad)
    if angle_max_deg < tilt_deg:
        report.problems.append(f"ANGLE_MAX is {angle_max_deg:g} deg, under the NMPC's tilt box of {tilt_deg:.1f} deg "
                               f"([nmpc] max_tilt_rad): ArduCopter would clip the attitudes it plans with; set "
                               f"ANGLE_MAX >= {math.ceil(tilt_deg * 100):d} or lower max_tilt_rad")
    _gcs_failsafe(s, report)
    if p["FS_THR_ENABLE"] == 0:
        report.warnings.append("FS_THR_ENABLE is 0: no radio failsafe")
    if p["FENCE_ENABLE"] == 0:
        report.warnings.append("FENCE_ENABLE is 0: the autopilot keeps no fence of its own")


def _gcs_failsafe(s: PreflightSnapshot, report: PreflightReport) -> None:
    """ArduCopter's GCS failsafe (FS_GCS_ENABLE) watches the heartbeats of one system id only, and only once
    it has heard one. When the ground station goes quiet it leaves GUIDED, and the daemon stops at the mode
    change; if that id were the daemon's own, the daemon's heartbeats would hold the failsafe off for good."""
    p = s.params
    name = next((n for n in GCS_SYSID_PARAMS if n in p), None)
    if "FS_GCS_ENABLE" not in p or name is None:
        return
    if p["FS_GCS_ENABLE"] == 0:
        report.warnings.append("FS_GCS_ENABLE is 0: losing the ground station does not stop the flight")
    elif int(p[name]) == s.own_system_id:
        report.problems.append(f"{name} is {int(p[name])}, the daemon's own system id: its heartbeats would keep "
                               f"ArduPilot's GCS failsafe (FS_GCS_ENABLE {int(p['FS_GCS_ENABLE'])}) from ever "
                               f"firing; set {name} to the ground station's id (255)")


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
