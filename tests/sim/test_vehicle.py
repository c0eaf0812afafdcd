"""The simulated ArduCopter's rules, driven directly (no sockets): masks, modes, RTL, missions, faults."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mavlink.ned import quaternion_ned_frd_from_enu_flu
from cableflight.sim.plant import Plant, PlantParams, PlantState
from cableflight.sim.vehicle import SimulatedCopter

HOME = (47.397742, 8.545594, 488.0)


def _copter() -> SimulatedCopter:
    plant = Plant(PlantParams(compensated_mass_kg=8.5), PlantState.at_rest([0.0, 0.0, 0.0]))
    return SimulatedCopter(plant, HOME, position_ready_after_s=0.0)


def _from_gcs(msg: object) -> object:
    msg._header = mav.MAVLink_header(msg._header.msgId, srcSystem=255, srcComponent=190)  # type: ignore[attr-defined]
    return msg


def _fly(v: SimulatedCopter, seconds: float) -> None:
    for _ in range(round(seconds / 0.01)):
        v.step(0.01)


def _airborne(v: SimulatedCopter, altitude_m: float = 10.0) -> None:
    assert v._set_mode(int(CopterMode.GUIDED))[0] == mav.MAV_RESULT_ACCEPTED
    assert v._arm(True, False)[0] == mav.MAV_RESULT_ACCEPTED
    assert v._takeoff(altitude_m)[0] == mav.MAV_RESULT_ACCEPTED
    _fly(v, 15.0)
    assert v.plant.state.position_m[2] == pytest.approx(altitude_m, abs=0.2)


def _target(pitch: float, mask: int = 7, q: list[float] | None = None, thrust: float = 0.5) -> object:
    quat = q if q is not None else [float(x) for x in quaternion_ned_frd_from_enu_flu(0.0, pitch, 0.0)]
    return _from_gcs(mav.MAVLink_set_attitude_target_message(0, 1, 1, mask, quat, 0.0, 0.0, 0.0, thrust))


def test_set_mode_message_is_acked_and_changes_the_mode() -> None:
    v = _copter()
    answers = v.receive(_from_gcs(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                               int(CopterMode.LOITER))))
    assert v.mode == CopterMode.LOITER
    assert answers[0].get_type() == "COMMAND_ACK" and answers[0].result == mav.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(
    ("mask", "quaternion", "why"),
    [
        (7 | 64, None, "throttle ignored"),
        (3, None, "body rates mixed (two ignored, one used)"),
        (7, [0.9, 0.0, 0.0, 0.0], "quaternion not unit length"),
    ],
)
def test_attitude_targets_arducopter_refuses_reset_guided_to_a_hold(mask: int, quaternion: list[float] | None,
                                                                     why: str) -> None:
    v = _copter()
    _airborne(v)
    v.receive(_target(0.2))
    assert v.guided.angle  # a good target is flown
    v.receive(_target(0.2, mask=mask, q=quaternion))
    assert not v.guided.angle, why  # mode_guided.init(true): back to holding
    _fly(v, 3.0)
    assert np.linalg.norm(v.plant.state.velocity_m_s[:2]) < 0.5


def test_attitude_targets_outside_guided_are_ignored() -> None:
    v = _copter()
    _airborne(v)
    v._set_mode(int(CopterMode.LOITER))
    v.receive(_target(0.3))
    _fly(v, 2.0)
    assert abs(v.plant.state.attitude_rad[1]) < 0.05 and not v.guided.angle


def test_rtl_climbs_returns_home_lands_and_disarms() -> None:
    v = _copter()
    _airborne(v, 5.0)
    v.position_target = np.array([20.0, 10.0, 5.0])
    _fly(v, 20.0)
    v._set_mode(int(CopterMode.RTL))
    peak = 0.0
    for _ in range(9000):
        v.step(0.01)
        peak = max(peak, float(v.plant.state.position_m[2]))
        if not v.armed:
            break
    assert peak >= 14.5  # RTL_ALT 15 m
    assert np.linalg.norm(v.plant.state.position_m[:2]) < 1.0 and v.landed and not v.armed


def test_brake_stops_and_holds() -> None:
    v = _copter()
    _airborne(v)
    for _ in range(20):
        v.receive(_target(0.2))
        _fly(v, 0.1)
    moving = float(np.linalg.norm(v.plant.state.velocity_m_s[:2]))
    v._set_mode(int(CopterMode.BRAKE))
    _fly(v, 8.0)
    assert moving > 2.0 and np.linalg.norm(v.plant.state.velocity_m_s[:2]) < 0.4  # the load still swings


def test_mission_clear_and_current_item() -> None:
    v = _copter()
    v.receive(_from_gcs(mav.MAVLink_mission_count_message(1, 1, 2, 0)))
    for seq in range(2):
        v.receive(_from_gcs(mav.MAVLink_mission_item_int_message(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0,
                                                                 473977420, 85455940, 10.0, 0)))
    assert len(v.missions[0]) == 2
    current = v.receive(_from_gcs(mav.MAVLink_mission_set_current_message(1, 1, 1)))
    assert current[0].get_type() == "MISSION_CURRENT" and current[0].seq == 1
    bad = v.receive(_from_gcs(mav.MAVLink_mission_set_current_message(1, 1, 5)))
    assert bad[0].get_type() == "MISSION_ACK" and bad[0].type == mav.MAV_MISSION_INVALID_SEQUENCE
    ack = v.receive(_from_gcs(mav.MAVLink_mission_clear_all_message(1, 1, 0)))
    assert ack[0].type == mav.MAV_MISSION_ACCEPTED and v.missions[0] == []


def test_out_of_order_item_is_refused_with_invalid_sequence() -> None:
    v = _copter()
    v.receive(_from_gcs(mav.MAVLink_mission_count_message(1, 1, 3, 0)))
    ack = v.receive(_from_gcs(mav.MAVLink_mission_item_int_message(1, 1, 2, 3, 16, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0)))
    assert ack[0].get_type() == "MISSION_ACK" and ack[0].type == mav.MAV_MISSION_INVALID_SEQUENCE


def test_parameters_read_and_write_with_their_types() -> None:
    v = _copter()
    all_params = v.receive(_from_gcs(mav.MAVLink_param_request_list_message(1, 1)))
    names = {m.param_id for m in all_params}
    for name in ("GUID_TIMEOUT", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "FS_GCS_ENABLE", "FENCE_ENABLE"):
        assert name in names
    echo = v.receive(_from_gcs(mav.MAVLink_param_set_message(1, 1, b"ANGLE_MAX", 2500.4, mav.MAV_PARAM_TYPE_INT16)))
    assert echo[0].param_value == 2500.0 and echo[0].param_type == mav.MAV_PARAM_TYPE_INT16
    assert v.receive(_from_gcs(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9))) == []
