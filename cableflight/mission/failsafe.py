"""Failsafe rules: from a snapshot of the flight's health to one verdict, with its reason. Pure.

The tiers, mildest first (a worse tier always wins):
    NOMINAL           everything fresh and in bounds
    PREDICT           the cable estimate missed a few updates: the NMPC flies on its own prediction
    NO_SWING_FEEDBACK the estimate is gone for longer (or the camera/estimator is down, or the NMPC fell
                      back): hold position with the cable state taken as hanging, no swing feedback
    HOLD              the daemon stops and hands the vehicle to the autopilot's BRAKE or LOITER: the
                      estimate is gone too long, the NMPC keeps failing, the cable swings beyond its
                      limit, or the predicted load position leaves the fence
    RETURN / LAND     battery low / critical: the autopilot's RTL or LAND
    LINK_LOST         the autopilot is silent: stop streaming, ArduPilot's own failsafes act; only an
                      operator command resumes
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cableflight.config import FailsafeConfig

__all__ = ["FailsafeLimits", "Health", "Tier", "Verdict", "evaluate", "limits_from_config"]


class Tier(IntEnum):
    """Ordered: a higher tier overrides a lower one."""

    NOMINAL = 0
    PREDICT = 1
    NO_SWING_FEEDBACK = 2
    HOLD = 3
    RETURN = 4
    LAND = 5
    LINK_LOST = 6


@dataclass(frozen=True, slots=True)
class FailsafeLimits:
    """Thresholds, each with the reason for its value."""

    # Three missed 5 ms updates are noise; the NMPC's 2 s prediction is good for a tenth of a second.
    predict_after_s: float = 0.015
    # Past a quarter of a swing period (3.9 s for 3.8 m) the prediction of the cable has drifted.
    no_swing_feedback_after_s: float = 0.5
    # Without feedback for this long, hand the vehicle back rather than fly blind with a load.
    hold_after_s: float = 3.0
    # Below this the estimator's own quality score (support of the detections) is not trusted.
    min_quality: float = 0.3
    # Beyond this the cable nears the landing gear of a typical octorotor (paper: kept below ~20 deg).
    max_cable_angle_rad: float = math.radians(30.0)
    # NMPC failures in a row before the fallback controller gives way to HOLD.
    max_nmpc_failures: int = 5
    # The autopilot's heartbeat and telemetry at >= 1 Hz: 3 s of silence is a lost link.
    link_timeout_s: float = 3.0
    # Battery percentages for RTL and LAND (ArduPilot's BATT_FS_* act on voltage; these act first).
    return_below_pct: int = 25
    land_below_pct: int = 12


@dataclass(frozen=True, slots=True)
class Health:
    """What the health task knows at one instant."""

    estimate_age_s: float  # since the newest valid cable estimate (inf: none yet)
    estimate_quality: float  # 0..1
    cable_angle_rad: float  # ||eta_L|| of the newest estimate
    camera_ok: bool
    estimator_ok: bool
    nmpc_failures_in_row: int
    autopilot_silent_s: float
    battery_pct: int  # -1: unknown
    predicted_load_in_fence: bool = True


@dataclass(frozen=True, slots=True)
class Verdict:
    tier: Tier
    reason: str


def limits_from_config(config: FailsafeConfig) -> FailsafeLimits:
    return FailsafeLimits(**config.model_dump())


def evaluate(h: Health, limits: FailsafeLimits) -> Verdict:
    """The worst tier that applies, and why."""
    checks = (_link, _battery, _fence, _swing, _nmpc, _sensors, _estimate)
    worst = Verdict(Tier.NOMINAL, "nominal")
    for check in checks:
        verdict = check(h, limits)
        if verdict is not None and verdict.tier > worst.tier:
            worst = verdict
    return worst


def _link(h: Health, lim: FailsafeLimits) -> Verdict | None:
    if h.autopilot_silent_s > lim.link_timeout_s:
        return Verdict(Tier.LINK_LOST, f"autopilot silent for {h.autopilot_silent_s:.1f} s")
    return None


def _battery(h: Health, lim: FailsafeLimits) -> Verdict | None:
    if 0 <= h.battery_pct < lim.land_below_pct:
        return Verdict(Tier.LAND, f"battery at {h.battery_pct} %")
    if 0 <= h.battery_pct < lim.return_below_pct:
        return Verdict(Tier.RETURN, f"battery at {h.battery_pct} %")
    return None


def _fence(h: Health, lim: FailsafeLimits) -> Verdict | None:
    return None if h.predicted_load_in_fence else Verdict(Tier.HOLD, "predicted load position outside the fence")


def _swing(h: Health, lim: FailsafeLimits) -> Verdict | None:
    if h.estimate_age_s <= lim.no_swing_feedback_after_s and h.cable_angle_rad > lim.max_cable_angle_rad:
        return Verdict(Tier.HOLD, f"cable at {math.degrees(h.cable_angle_rad):.1f} deg, limit "
                                  f"{math.degrees(lim.max_cable_angle_rad):.0f} deg")
    return None


def _nmpc(h: Health, lim: FailsafeLimits) -> Verdict | None:
    if h.nmpc_failures_in_row >= lim.max_nmpc_failures:
        return Verdict(Tier.HOLD, f"NMPC failed {h.nmpc_failures_in_row} times in a row")
    if h.nmpc_failures_in_row > 0:
        return Verdict(Tier.NO_SWING_FEEDBACK, "NMPC failed: fallback controller")
    return None


def _sensors(h: Health, lim: FailsafeLimits) -> Verdict | None:
    if not h.camera_ok or not h.estimator_ok:
        what = "camera" if not h.camera_ok else "estimator"
        tier = Tier.HOLD if h.estimate_age_s > lim.hold_after_s else Tier.NO_SWING_FEEDBACK
        return Verdict(tier, f"{what} down for {h.estimate_age_s:.1f} s")
    return None


def _estimate(h: Health, lim: FailsafeLimits) -> Verdict | None:
    age = h.estimate_age_s
    if age > lim.hold_after_s:
        return Verdict(Tier.HOLD, f"no cable estimate for {age:.1f} s")
    if age > lim.no_swing_feedback_after_s:
        return Verdict(Tier.NO_SWING_FEEDBACK, f"no cable estimate for {age:.2f} s")
    if age > lim.predict_after_s:
        return Verdict(Tier.PREDICT, f"cable estimate {1000 * age:.0f} ms old")
    if h.estimate_quality < lim.min_quality:
        return Verdict(Tier.PREDICT, f"cable estimate quality {h.estimate_quality:.2f}")
    return None
