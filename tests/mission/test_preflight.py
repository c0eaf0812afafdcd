"""Preflight's verdict on a snapshot of the vehicle and the daemon: each problem named in one line."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cableflight.mission.preflight import PreflightSnapshot, check

GOOD_PARAMS = {"GUID_TIMEOUT": 3.0, "GUID_OPTIONS": 0.0, "FS_THR_ENABLE": 1.0, "FENCE_ENABLE": 1.0}


def _ready(**changes: object) -> PreflightSnapshot:
    snapshot = PreflightSnapshot(params=dict(GOOD_PARAMS), camera_event_age_s=0.01, estimator_running_for_s=5.0,
                                 ekf_position_ok=True, battery_pct=90, references_m=np.zeros((0, 3)),
                                 references_in_fence=True)
    return dataclasses.replace(snapshot, **changes)


def test_a_ready_vehicle_passes() -> None:
    report = check(_ready())
    assert report.passed and report.reason == "passed"


@pytest.mark.parametrize("options", [8, 8 | 1, 8 | 64])
def test_guid_options_bit_3_is_refused_naming_the_parameter_and_the_value_to_set(options: int) -> None:
    # With bit 3 ArduCopter reads the thrust field as raw thrust; the daemon commands a climb rate.
    report = check(_ready(params=GOOD_PARAMS | {"GUID_OPTIONS": float(options)}))
    assert not report.passed and len(report.problems) == 1
    assert f"GUID_OPTIONS is {options}" in report.reason and f"set GUID_OPTIONS = {options & ~8}" in report.reason


@pytest.mark.parametrize("options", [1, 64, 1 | 2 | 4])
def test_guid_options_without_bit_3_pass(options: int) -> None:
    assert check(_ready(params=GOOD_PARAMS | {"GUID_OPTIONS": float(options)})).passed


def test_each_missing_readiness_is_its_own_problem() -> None:
    report = check(_ready(camera_event_age_s=math.inf, ekf_position_ok=False, battery_pct=10))
    assert report.problems == ["camera not streaming", "no position estimate (EKF)", "battery at 10 %"]
