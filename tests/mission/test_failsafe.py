"""Each failsafe tier from the health it follows from; the worst one wins."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cableflight.mission.failsafe import FailsafeLimits, Health, Tier, evaluate

LIMITS = FailsafeLimits()
GOOD = Health(estimate_age_s=0.005, estimate_quality=0.9, cable_angle_rad=0.1, camera_ok=True, estimator_ok=True,
              nmpc_failures_in_row=0, autopilot_silent_s=0.1, battery_pct=80)


@pytest.mark.parametrize(
    ("change", "tier", "reason"),
    [
        ({}, Tier.NOMINAL, "nominal"),
        ({"estimate_age_s": 0.05}, Tier.PREDICT, "50 ms old"),
        ({"estimate_quality": 0.1}, Tier.PREDICT, "quality 0.10"),
        ({"estimate_age_s": 1.0}, Tier.NO_SWING_FEEDBACK, "no cable estimate for 1.00 s"),
        ({"estimate_age_s": 5.0}, Tier.HOLD, "no cable estimate for 5.0 s"),
        ({"camera_ok": False, "estimate_age_s": 0.2}, Tier.NO_SWING_FEEDBACK, "camera down"),
        ({"camera_ok": False, "estimate_age_s": 4.0}, Tier.HOLD, "camera down for 4.0 s"),
        ({"estimator_ok": False, "estimate_age_s": 0.2}, Tier.NO_SWING_FEEDBACK, "estimator down"),
        ({"cable_angle_rad": math.radians(35.0)}, Tier.HOLD, "cable at 35.0 deg, limit 30 deg"),
        ({"nmpc_failures_in_row": 1}, Tier.NO_SWING_FEEDBACK, "fallback controller"),
        ({"nmpc_failures_in_row": 5}, Tier.HOLD, "NMPC failed 5 times in a row"),
        ({"predicted_load_in_fence": False}, Tier.HOLD, "outside the fence"),
        ({"battery_pct": 20}, Tier.RETURN, "battery at 20 %"),
        ({"battery_pct": 10}, Tier.LAND, "battery at 10 %"),
        ({"autopilot_silent_s": 3.5}, Tier.LINK_LOST, "autopilot silent for 3.5 s"),
    ],
)
def test_each_tier(change: dict[str, object], tier: Tier, reason: str) -> None:
    verdict = evaluate(replace(GOOD, **change), LIMITS)  # type: ignore[arg-type]
    assert verdict.tier is tier and reason in verdict.reason


def test_an_old_estimate_does_not_trip_the_swing_limit() -> None:
    # A large angle in an estimate we no longer trust is the staleness tier's business, not the swing's.
    verdict = evaluate(replace(GOOD, cable_angle_rad=math.radians(40.0), estimate_age_s=1.0), LIMITS)
    assert verdict.tier is Tier.NO_SWING_FEEDBACK


@given(age=st.floats(0.0, 10.0), silent=st.floats(0.0, 10.0), battery=st.integers(-1, 100),
       failures=st.integers(0, 10), camera=st.booleans(), fence=st.booleans())
def test_the_worst_applicable_tier_wins(age: float, silent: float, battery: int, failures: int, camera: bool,
                                        fence: bool) -> None:
    h = replace(GOOD, estimate_age_s=age, autopilot_silent_s=silent, battery_pct=battery,
                nmpc_failures_in_row=failures, camera_ok=camera, predicted_load_in_fence=fence)
    verdict = evaluate(h, LIMITS)
    if silent > LIMITS.link_timeout_s:
        assert verdict.tier is Tier.LINK_LOST
    elif 0 <= battery < LIMITS.land_below_pct:
        assert verdict.tier is Tier.LAND
    for single in (replace(GOOD, estimate_age_s=age), replace(GOOD, nmpc_failures_in_row=failures),
                   replace(GOOD, predicted_load_in_fence=fence), replace(GOOD, battery_pct=battery)):
        assert verdict.tier >= evaluate(single, LIMITS).tier  # adding faults never makes it milder


def test_config_defaults_are_the_limits_defaults() -> None:
    from cableflight.config import Config, parse_config
    from cableflight.errors import ConfigError
    from cableflight.mission.failsafe import limits_from_config

    limits = limits_from_config(Config().failsafe)
    assert limits.hold_after_s == LIMITS.hold_after_s
    assert abs(limits.max_cable_angle_rad - LIMITS.max_cable_angle_rad) < 1e-4
    with pytest.raises(ConfigError, match="predict_after_s < no_swing_feedback_after_s < hold_after_s"):
        parse_config({"failsafe": {"hold_after_s": 0.1}}, "c.toml")
