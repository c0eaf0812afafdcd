"""Preflight's verdict on a snapshot of the vehicle and the daemon: each problem named in one line."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mavlink.ardupilot import thrust_from_climb_rate
from cableflight.mission.preflight import PreflightSnapshot, check

GOOD_PARAMS = {"GUID_TIMEOUT": 3.0, "GUID_OPTIONS": 0.0, "FS_THR_ENABLE": 1.0, "FENCE_ENABLE": 1.0,
               "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0, "ANGLE_MAX": 3000.0, "FS_GCS_ENABLE": 1.0,
               "SYSID_MYGCS": 255.0}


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


@pytest.mark.parametrize("name", ["WPNAV_SPEED_UP", "WPNAV_SPEED_DN"])
def test_a_zero_climb_speed_is_refused_and_never_divides_by_zero(name: str) -> None:
    report = check(_ready(params=GOOD_PARAMS | {name: 0.0}))
    assert not report.passed and report.problems[0].startswith(f"{name} is 0 cm/s")
    assert thrust_from_climb_rate(1.0, 0.0, 0.0) == 0.5 == thrust_from_climb_rate(-1.0, 0.0, 0.0)  # hold height


def test_an_angle_max_under_the_nmpc_tilt_box_is_refused_with_the_value_to_set() -> None:
    tilt = math.radians(25.0)
    assert check(_ready(params=GOOD_PARAMS | {"ANGLE_MAX": 2500.0}, max_tilt_rad=tilt)).passed
    report = check(_ready(params=GOOD_PARAMS | {"ANGLE_MAX": 2000.0}, max_tilt_rad=tilt))
    assert report.problems == ["ANGLE_MAX is 20 deg, under the NMPC's tilt box of 25.0 deg ([nmpc] max_tilt_rad): "
                               "ArduCopter would clip the attitudes it plans with; set ANGLE_MAX >= 2500 or lower "
                               "max_tilt_rad"]


def test_a_parameter_the_vehicle_did_not_give_is_named() -> None:
    params = {k: v for k, v in GOOD_PARAMS.items() if k != "ANGLE_MAX"}
    assert check(_ready(params=params)).problems == ["parameters not read: ANGLE_MAX"]


@pytest.mark.parametrize(("vehicle_type", "flies"), [(mav.MAV_TYPE_QUADROTOR, True), (mav.MAV_TYPE_OCTOROTOR, True),
                                                     (mav.MAV_TYPE_HELICOPTER, False), (mav.MAV_TYPE_FIXED_WING, False),
                                                     (mav.MAV_TYPE_GROUND_ROVER, False), (None, True)])
def test_only_a_multirotor_is_flown(vehicle_type: int | None, flies: bool) -> None:
    report = check(_ready(vehicle_type=vehicle_type))
    assert report.passed is flies
    if not flies:
        assert report.problems == [f"the vehicle is MAV_TYPE {vehicle_type}, not a multirotor: the NMPC's model "
                                   f"(Eq. 5) is a multirotor's attitude and thrust"]


@pytest.mark.parametrize("name", ["SYSID_MYGCS", "MAV_GCS_SYSID"])
def test_a_gcs_failsafe_watching_the_daemons_own_id_is_refused(name: str) -> None:
    # ArduCopter <= 4.6 calls it SYSID_MYGCS, 4.7 MAV_GCS_SYSID: the daemon's heartbeats would hold it off.
    params = {k: v for k, v in GOOD_PARAMS.items() if k != "SYSID_MYGCS"} | {name: 1.0}
    assert check(_ready(params=params, own_system_id=1)).problems == [
        f"{name} is 1, the daemon's own system id: its heartbeats would keep ArduPilot's GCS failsafe "
        f"(FS_GCS_ENABLE 1) from ever firing; set {name} to the ground station's id (255)"]
    assert check(_ready(params=params, own_system_id=2)).passed


def test_without_a_gcs_failsafe_a_warning_not_a_refusal() -> None:
    report = check(_ready(params=GOOD_PARAMS | {"FS_GCS_ENABLE": 0.0, "SYSID_MYGCS": 1.0}, own_system_id=1))
    assert report.passed
    assert "FS_GCS_ENABLE is 0: losing the ground station does not stop the flight" in report.warnings
    no_id = {k: v for k, v in GOOD_PARAMS.items() if k != "SYSID_MYGCS"}  # a firmware with neither name
    assert check(_ready(params=no_id)).passed
