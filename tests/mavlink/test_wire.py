"""Wire-level: our MAVLink link against the simulated ArduCopter over loopback TCP."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from cableflight.mavlink.ardupilot import CopterMode, climb_rate_from_thrust, thrust_from_climb_rate
from cableflight.mavlink.attitude_target import AttitudeTarget
from cableflight.mavlink.commands import CommandError
from cableflight.mavlink.mission_transfer import download_mission, upload_mission
from cableflight.mission.files import read_mission
from cableflight.sim.vehicle import VehicleFaults

from .conftest import Rig, horizontal_velocity, run


def test_connects_reads_thrust_mapping_and_telemetry() -> None:
    async def body(r: Rig) -> None:
        ap = r.autopilot
        assert ap.sender.mapping.speed_up_cm_s == 250.0 and ap.sender.mapping.speed_dn_cm_s == 150.0
        await r.until(lambda: ap.telemetry.home is not None and ap.telemetry.ekf_position_ok, 10, "home and EKF")
        assert ap.telemetry.mode == CopterMode.STABILIZE and not ap.telemetry.armed
        assert ap.link.autopilot_alive and ap.clock is not None
        await r.until(lambda: ap.telemetry.cable_truth is not None, 2, "cable truth stream")
        # Our heartbeat: an onboard controller with the vehicle's system id, not a GCS.
        await r.sim_sleep(1.5)
        ours = [m for m in r.vehicle.received if m.get_type() == "HEARTBEAT"]
        assert ours and ours[-1].type == 18 and ours[-1].get_srcComponent() == 191 and ours[-1].get_srcSystem() == 1

    run(body)


def test_arming_is_refused_without_position_or_outside_guided() -> None:
    async def body(r: Rig) -> None:
        c = r.autopilot.commander
        with pytest.raises(CommandError, match="Need Position Estimate"):
            await c.set_mode("STABILIZE")
            await c.arm()
        await r.sim_sleep(5.5)
        refused = r"COMPONENT_ARM_DISARM: autopilot answered FAILED \(Arm: Mode not armable"
        with pytest.raises(CommandError, match=refused):
            await c.arm()
        with pytest.raises(CommandError, match="NAV_TAKEOFF: autopilot answered FAILED"):
            await c.takeoff(10.0)  # not armed, not in GUIDED: refused, and said so
        with pytest.raises(CommandError, match="UNSUPPORTED"):
            await c.command(31010)  # a user command this vehicle does not know

    run(body, position_ready_after_s=5.0)


def test_takeoff_modes_and_their_acks() -> None:
    async def body(r: Rig) -> None:
        await r.airborne(8.0)
        c, tm = r.autopilot.commander, r.autopilot.telemetry
        assert tm.armed and tm.mode == CopterMode.GUIDED and tm.in_air
        for mode in ("LOITER", "BRAKE", "GUIDED"):
            await c.set_mode(mode)
            await r.until(lambda m=mode: tm.mode == CopterMode[m], 2, f"heartbeat in {mode}")
        with pytest.raises(CommandError, match="DISARM: autopilot answered FAILED"):
            await c.disarm()  # in the air, not forced
        await c.land()
        await r.until(lambda: not tm.armed, 30, "touchdown and disarm in LAND")
        assert abs(tm.position_m[2]) < 0.05

    run(body)


def test_a_rejected_mode_change_is_an_error() -> None:
    async def body(r: Rig) -> None:
        with pytest.raises(CommandError, match="DO_SET_MODE: autopilot answered FAILED"):
            await r.autopilot.commander.set_mode("LOITER")

    run(body, faults=VehicleFaults(rejected_modes=frozenset({CopterMode.LOITER})))


@pytest.mark.parametrize(
    ("yaw_deg", "roll", "pitch", "expected_direction"),
    [
        (0.0, 0.0, 0.1, (1.0, 0.0)),   # facing east, nose down (FLU pitch +): accelerates east
        (0.0, 0.0, -0.1, (-1.0, 0.0)),  # nose up: west
        (0.0, 0.1, 0.0, (0.0, -1.0)),   # facing east, right side down (FLU roll +): to the right = south
        (0.0, -0.1, 0.0, (0.0, 1.0)),   # left side down: north
        (90.0, 0.0, 0.1, (0.0, 1.0)),   # facing north, nose down: north
        (90.0, 0.1, 0.0, (1.0, 0.0)),   # facing north, right side down: east
    ],
)
def test_attitude_targets_move_the_vehicle_the_right_way(yaw_deg: float, roll: float, pitch: float,
                                                        expected_direction: tuple[float, float]) -> None:
    async def body(r: Rig) -> None:
        await r.airborne(10.0)
        yaw = math.radians(yaw_deg)
        await r.stream_for(AttitudeTarget(0.0, 0.0, yaw, 0.0), 3.0)  # turn to the heading first, level
        v0 = horizontal_velocity(r)
        await r.stream_for(AttitudeTarget(roll, pitch, yaw, 0.0), 2.0)
        v = horizontal_velocity(r) - v0
        direction = v / np.linalg.norm(v)
        assert np.linalg.norm(v) > 0.8, v
        assert direction @ np.asarray(expected_direction) > 0.95, (v, expected_direction)
        assert abs(r.autopilot.telemetry.velocity_m_s[2]) < 0.3  # climb 0: height held

    run(body)


@pytest.mark.parametrize("speed_up_cm_s", [250.0, 400.0])
def test_climb_rate_mapping_for_wpnav_speed_up(speed_up_cm_s: float) -> None:
    async def body(r: Rig) -> None:
        ap = r.autopilot
        await ap.commander.set_param("WPNAV_SPEED_UP", speed_up_cm_s)
        ap.configured.clear()
        await ap._configure()  # a reconnect re-reads the mapping; here, directly
        await r.airborne(6.0)
        await r.stream_for(AttitudeTarget(0.0, 0.0, 0.0, 1.0), 3.0)
        assert ap.telemetry.velocity_m_s[2] == pytest.approx(1.0, abs=0.15)
        sent = [m for m in r.vehicle.received if m.get_type() == "SET_ATTITUDE_TARGET"][-1]
        assert sent.thrust == pytest.approx(thrust_from_climb_rate(1.0, speed_up_cm_s, 150.0))
        assert climb_rate_from_thrust(sent.thrust, speed_up_cm_s, 150.0) == pytest.approx(1.0)
        assert sent.type_mask == 7  # body rates ignored, all three

    run(body)


def test_descent_uses_wpnav_speed_dn() -> None:
    async def body(r: Rig) -> None:
        await r.airborne(10.0)
        await r.stream_for(AttitudeTarget(0.0, 0.0, 0.0, -0.6), 3.0)
        assert r.autopilot.telemetry.velocity_m_s[2] == pytest.approx(-0.6, abs=0.12)
        sent = [m for m in r.vehicle.received if m.get_type() == "SET_ATTITUDE_TARGET"][-1]
        assert sent.thrust == pytest.approx(0.5 - 0.5 * 60 / 150)

    run(body)


def test_guid_timeout_levels_the_vehicle() -> None:
    async def body(r: Rig) -> None:
        await r.airborne(10.0)
        await r.stream_for(AttitudeTarget(0.0, 0.15, 0.0, 0.0), 1.0)
        r.autopilot.stop_streaming()
        await r.sim_sleep(1.5)
        assert r.autopilot.telemetry.attitude_rad[1] == pytest.approx(0.15, abs=0.02)  # still held
        await r.sim_sleep(2.5)
        assert abs(r.autopilot.telemetry.attitude_rad[1]) < 0.02  # GUID_TIMEOUT (3 s) levelled it

    run(body)


def test_mission_round_trip_over_the_protocol() -> None:
    async def body(r: Rig) -> None:
        from pathlib import Path

        mission = read_mission(Path(__file__).resolve().parents[2] / "missions" / "square-5m.plan")
        items = mission.autopilot_items()
        await upload_mission(r.autopilot.link, items)
        assert len(r.vehicle.missions[0]) == len(items)
        back = await download_mission(r.autopilot.link)
        assert [(i.seq, i.command, i.frame) for i in back] == [(i.seq, i.command, i.frame) for i in items]
        np.testing.assert_allclose([(i.x, i.y, i.z) for i in back], [(i.x, i.y, i.z) for i in items], atol=1e-7)

    run(body)


def test_mission_upload_survives_lost_frames() -> None:
    async def body(r: Rig) -> None:
        from pathlib import Path

        items = read_mission(Path(__file__).resolve().parents[2] / "missions" / "square-5m.plan").autopilot_items()
        r.vehicle.faults.drop_probability = 0.15
        await upload_mission(r.autopilot.link, items, timeout_s=0.3)
        r.vehicle.faults.drop_probability = 0.0
        assert [m.seq for m in r.vehicle.missions[0]] == list(range(len(items)))

    run(body)


def test_reconnects_after_the_link_drops() -> None:
    async def body(r: Rig) -> None:
        link = r.autopilot.link
        r.server.disconnect_all()
        await r.until(lambda: link.stats["reconnects"] >= 1, 20, "the loss to be seen")
        await r.until(lambda: link.connected.is_set() and link.autopilot_alive, 30, "reconnection")
        await r.autopilot.commander.set_mode("GUIDED")  # commands work again

    run(body)


def test_setup_that_loses_an_answer_is_tried_again_on_the_same_link() -> None:
    async def body(r: Rig) -> None:
        reads = [m for m in r.vehicle.received if m.get_type() == "PARAM_REQUEST_READ"]
        first = [m for m in reads if m.param_id == "WPNAV_SPEED_UP"]
        assert len(first) == 4  # three unanswered, then the retried setup's answer
        assert r.autopilot.link.stats["reconnects"] == 0  # the link stayed up throughout
        assert r.autopilot.sender.mapping.speed_up_cm_s == r.vehicle.params["WPNAV_SPEED_UP"][0]

    run(body, faults=VehicleFaults(param_reads_ignored=3))


def test_corrupted_bytes_are_counted_and_survived() -> None:
    """One frame in ten with a flipped byte: counted, and the link still carries commands. A flipped length
    byte can swallow the frames after it, an ACK among them, so a command may need its retries and, now
    and then (seen once in a CI run, 2026-12-21) a second call: that is survival, not a fault."""

    async def body(r: Rig) -> None:
        await r.sim_sleep(3.0)
        assert r.autopilot.link.stats["bad"] > 0
        try:
            await r.autopilot.commander.set_mode("GUIDED")
        except CommandError:
            await r.autopilot.commander.set_mode("GUIDED")

    run(body, faults=VehicleFaults(corrupt_probability=0.1))


def test_a_noisy_line_is_counted_and_the_link_carries_on() -> None:
    """200 ms of the vehicle's frames cut short, with bad CRCs and run into random bytes: counted as bad
    data, none taken as a message, and the next command goes through."""

    async def body(r: Rig) -> None:
        await r.sim_sleep(1.0)
        stats = r.autopilot.link.stats
        bad, received = stats["bad"], stats["received"]
        r.vehicle.faults.line_noise_until_s = r.vehicle.now_s + 0.2
        await r.sim_sleep(0.5)
        assert stats["bad"] > bad + 5 and stats["received"] > received  # noise counted, good frames taken
        await r.autopilot.commander.set_mode("GUIDED")
        assert r.vehicle.mode.name == "GUIDED"

    run(body)


def test_liveness_is_any_message_not_only_heartbeats() -> None:
    async def body(r: Rig) -> None:
        link = r.autopilot.link
        r.vehicle.faults.heartbeat_stopped = True
        await r.sim_sleep(40.0)  # 4 s of wall time at 10x: past the 3 s liveness window
        assert link.autopilot_alive  # telemetry still flows
        r.vehicle.faults.drop_probability = 1.0  # now nothing at all
        await r.until(lambda: not link.autopilot_alive, 60.0, "the silence to be noticed")

    run(body)


def test_attitude_targets_are_rate_limited_and_timed() -> None:
    async def body(r: Rig) -> None:
        sender = r.autopilot.sender
        started = time.monotonic()
        for _ in range(300):  # far faster than 100 Hz
            r.autopilot.stream(AttitudeTarget(0.0, 0.0, 0.0, 0.0))
            await asyncio.sleep(0.001)
        elapsed = time.monotonic() - started
        await asyncio.sleep(0.05)
        intervals = np.asarray(sender.intervals_s)
        assert len(intervals) > 10 and sender.sent <= 1.25 + elapsed / sender.min_interval_s + 5  # 5: the tail
        # At most max_rate_hz on average; only the quarter token of slack ever goes early, and only once.
        assert intervals.min() >= sender.min_interval_s * 0.74 and np.median(intervals) >= sender.min_interval_s * 0.95
        assert max(sender.latencies_s) <= sender.min_interval_s + 0.01  # the newest never waits beyond one slot

    run(body)


def test_signed_frames_carry_a_signature_the_peer_accepts() -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from cableflight.mavlink.link import MavLink

    key = bytes(range(32))
    link = MavLink("tcp:127.0.0.1:5760", signing_key=key)
    frame = mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(link._codec)
    assert frame[2] & mav.MAVLINK_IFLAG_SIGNED and len(frame) == 12 + 9 + 13
    peer = mav.MAVLink(None)
    peer.signing.secret_key = key
    assert [m.get_type() for m in peer.parse_buffer(frame)] == ["HEARTBEAT"]
    wrong = mav.MAVLink(None)
    wrong.signing.secret_key = bytes(32)
    wrong.robust_parsing = True
    assert [m.get_type() for m in wrong.parse_buffer(frame) or []] in ([], ["BAD_DATA"])


def test_delayed_answers_still_complete_commands() -> None:
    async def body(r: Rig) -> None:
        import time as _time

        started = _time.monotonic()
        await r.autopilot.commander.set_mode("GUIDED")
        assert _time.monotonic() - started >= 0.3  # every answer arrived 0.3 s late, and was waited for

    run(body, faults=VehicleFaults(delay_s=0.3))


def test_a_refused_mission_reports_the_autopilots_reason() -> None:
    from cableflight.mavlink.mission_transfer import MissionTransferError
    from cableflight.mission.plan import MissionItem

    async def body(r: Rig) -> None:
        items = [MissionItem(0, 0, 16, x=47.39, y=8.54, z=488.0), MissionItem(1, 4, 16, x=47.39, y=8.54, z=10.0)]
        with pytest.raises(MissionTransferError, match="mission upload refused: UNSUPPORTED_FRAME"):
            await upload_mission(r.autopilot.link, items)

    run(body)


def test_battery_landed_state_and_status_texts_arrive() -> None:
    async def body(r: Rig) -> None:
        tm = r.autopilot.telemetry
        await r.until(lambda: tm.battery_remaining_pct > 0 and math.isfinite(tm.battery_voltage_v), 10, "battery")
        from pymavlink.dialects.v20 import ardupilotmega as mav

        assert tm.landed_state == mav.MAV_LANDED_STATE_ON_GROUND and 19.0 < tm.battery_voltage_v < 25.3
        await r.until(lambda: tm.ekf_position_ok, 10, "a position estimate")
        with pytest.raises(CommandError, match=r"\(Arm: Mode not armable\)"):
            await r.autopilot.commander.arm()  # in STABILIZE: refused with a status text
        assert any("Mode not armable" in text for _, _, text in tm.status_texts)

    run(body)
