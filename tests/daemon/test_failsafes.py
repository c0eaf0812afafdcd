"""Each failsafe, injected where it happens, against the real daemon: the transition and what reached the vehicle."""

from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path

import numpy as np

from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mission.geodesy import geodetic_from_enu
from cableflight.mission.plan import Fence
from cableflight.mission.states import FlightState
from cableflight.sim.camera_source import SimCameraFeed
from cableflight.sim.dry_run import DEFAULT_HOME, leg_mission
from tests.daemon.conftest import Flight, flight_config, fly, records


def _verdict_tiers(tmp: Path) -> list[object]:
    return [r["tier"] for r in records(tmp, "verdict")]


def test_a_camera_unplugged_steps_down_the_tiers_to_hold_and_brake(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        await f.until(lambda: f.daemon.ap.sender.sent > 10, 10.0, "streaming on the estimates")
        source = f.daemon.source
        assert isinstance(source, SimCameraFeed)
        source.unplug(6.0)
        await f.state(FlightState.HOLD, 10.0)
        hold_at = f.vehicle.now_s
        await f.until(lambda: f.vehicle.mode == CopterMode.BRAKE, 5.0, "BRAKE on the vehicle")
        assert f.targets_after(hold_at + 0.05) == 0  # streaming stopped with the transition
        await f.until(lambda: source.restarts >= 1, 10.0, "the camera reconnected")
        assert f.daemon.state is FlightState.HOLD  # back, but only the operator resumes

    fly(tmp_path, body)
    verdicts = records(tmp_path, "verdict")
    hold = max(i for i, v in enumerate(verdicts) if v["tier"] == "HOLD")
    # The camera gone: no swing feedback at once (no point predicting a cable nobody sees), HOLD after 3 s.
    assert verdicts[hold - 1]["tier"] == "NO_SWING_FEEDBACK" and "camera down" in str(verdicts[hold - 1]["reason"])
    assert "camera down" in str(verdicts[hold]["reason"])
    modes = {r["mode"] for r in records(tmp_path, "command")}
    assert {"control_normal", "control_no_swing"} <= modes


def test_a_short_estimate_gap_flies_on_the_nmpc_prediction(tmp_path: Path) -> None:
    stall: list[float] = []

    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        await f.until(lambda: f.daemon.verdict.reason == "nominal", 10.0, "estimates")
        pid = f.daemon.worker._process.pid
        stall.append(time.monotonic())
        os.kill(pid, signal.SIGSTOP)  # the estimator stalls (a busy core, a page-fault storm) ...
        await asyncio.sleep(0.2)
        os.kill(pid, signal.SIGCONT)  # ... and comes back well inside no_swing_feedback_after_s
        await f.until(lambda: f.daemon.verdict.reason == "nominal", 5.0, "estimates again")
        assert f.daemon.state is FlightState.ACTIVE

    fly(tmp_path, body)
    during = [r for r in records(tmp_path, "verdict") if stall[0] <= float(r["t_s"]) <= stall[0] + 0.3]
    assert [r["tier"] for r in during][:1] == ["PREDICT"]
    commands = [r for r in records(tmp_path, "command") if stall[0] <= float(r["t_s"]) <= stall[0] + 0.3]
    assert "NO_SWING_FEEDBACK" not in {r["tier"] for r in during}, [(c["status"], c["solve_ms"]) for c in commands]
    assert {r["mode"] for r in commands} >= {"control_predict"}
    assert not [r for r in records(tmp_path, "transition") if r["to"] == "hold"]


def test_an_estimator_crash_is_restarted_and_the_flight_carries_on(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        os.kill(f.daemon.worker._process.pid, signal.SIGKILL)
        await f.until(lambda: f.daemon.worker.restarts >= 1, 10.0, "the estimator restarted")
        await f.until(lambda: f.daemon.verdict.reason == "nominal", 15.0, "estimates again")
        assert f.daemon.state is FlightState.ACTIVE  # back within hold_after_s: the mission continues

    fly(tmp_path, body, config=flight_config(hold_after_s=8.0))
    assert records(tmp_path, "estimator_down")
    assert "NO_SWING_FEEDBACK" in _verdict_tiers(tmp_path)


def test_nmpc_deadline_overruns_fall_back_then_hold_and_an_operator_resumes(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        deadline = f.daemon.control.loop.deadline_s
        f.daemon.control.loop.deadline_s = 1e-7  # every solve is late: the fallback answers instead
        await f.state(FlightState.HOLD, 5.0)
        await f.until(lambda: f.vehicle.mode == CopterMode.BRAKE, 5.0, "BRAKE on the vehicle")
        f.daemon.control.loop.deadline_s = deadline  # the solver is itself again; the operator resumes
        resumed_at = f.vehicle.now_s
        assert (await f.daemon.operator_commands("resume"))["ok"]
        # The five failures before the HOLD must not hold it again before a new step has run (the fault
        # campaign found resume after resume undone within a millisecond).
        await f.targets(50, resumed_at, "after the resume")
        assert f.daemon.state is FlightState.ACTIVE

    fly(tmp_path, body)
    commands = records(tmp_path, "command")
    fallback = [c for c in commands if c["source"] == "fallback"]
    assert len(fallback) == 5 and all(str(c["status"]).startswith("late") for c in fallback)
    hold = [r for r in records(tmp_path, "transition") if r["to"] == "hold"]
    assert len(hold) == 1 and "NMPC failed 5 times in a row" in str(hold[0]["reason"])


def test_link_loss_stops_streaming_and_needs_the_operator(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        f.vehicle.faults.drop_probability = 1.0  # the radio goes quiet both ways
        await f.state(FlightState.FAILSAFE, 10.0)
        f.vehicle.faults.drop_probability = 0.0
        back_at = f.vehicle.now_s
        await f.until(lambda: f.daemon.ap.link.autopilot_alive, 10.0, "the link back")
        await f.until(lambda: f.vehicle.now_s > back_at + 3.0, 10.0, "3 s with the link back")
        assert f.daemon.state is FlightState.FAILSAFE and f.targets_after(back_at) == 0
        reply = await f.daemon.operator_commands("resume")
        assert reply["ok"] and f.daemon.state is FlightState.CONNECTED  # a new preflight, never straight back

    fly(tmp_path, body)


def test_a_pilot_switching_to_loiter_stops_streaming_at_once(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        f.vehicle._set_mode(int(CopterMode.LOITER))  # the RC mode switch, inside the autopilot
        switched_at = f.vehicle.now_s
        await f.state(FlightState.FAILSAFE, 5.0)
        await f.until(lambda: f.vehicle.now_s > switched_at + 2.0, 5.0, "2 s after the switch")
        assert f.targets_after(switched_at + 1.2) == 0  # heartbeat at 1 Hz, then nothing more
        assert f.vehicle.mode == CopterMode.LOITER  # the daemon does not fight the pilot

    fly(tmp_path, body)


def test_battery_low_returns_then_lands(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        capacity = f.vehicle.params["BATT_CAPACITY"][0]
        f.vehicle.used_mAh = 0.7 * capacity  # 30 % left ...
        f.vehicle.faults.battery_drain_factor = 0.033 * capacity * 3.6 / 30.0  # ... and 3.3 %/s going
        seen = f.daemon.flight
        await f.until(lambda: seen.vehicle is not None and seen.vehicle.mode == "LAND", 30.0, "LAND seen")

    fly(tmp_path, body)
    moves = [(r["frm"], r["to"]) for r in records(tmp_path, "transition")]
    assert moves.index(("active", "returning")) < moves.index(("returning", "landing"))
    modes = [r["mode"] for r in records(tmp_path, "vehicle_mode")]
    assert modes.index("RTL") < modes.index("LAND")  # what the vehicle was told, in that order


def test_a_swing_past_the_limit_holds(tmp_path: Path) -> None:
    async def body(f: Flight) -> None:
        await f.state(FlightState.HOLD, 60.0)
        await f.until(lambda: f.vehicle.mode == CopterMode.BRAKE, 5.0, "BRAKE on the vehicle")

    fly(tmp_path, body, config=flight_config(max_cable_angle_rad=0.07))  # 4 deg: the first leg swings more
    hold = [r for r in records(tmp_path, "transition") if r["to"] == "hold"]
    assert "cable at" in str(hold[0]["reason"]) and "limit 4 deg" in str(hold[0]["reason"])


def test_the_predicted_load_leaving_the_fence_holds(tmp_path: Path) -> None:
    # A fence that ends 0.05 m past the waypoint: the vehicle stays inside, the load it carries swings out
    # (up to 9.7 deg on a 1.74 m line: about 0.3 m past the vehicle). At 0.15 m only an estimate that
    # overshot the swing (the rules detector's, 10.4 deg) crossed it; the pencil's (9.9 deg) did not.
    fence = Fence(polygons=(_box_around_home(-5.0, 10.05, -5.0, 5.0),))
    mission = leg_mission(east_m=10.0, fence=fence)

    async def body(f: Flight) -> None:
        await f.state(FlightState.HOLD, 60.0)

    fly(tmp_path, body, mission=mission)
    hold = [r for r in records(tmp_path, "transition") if r["to"] == "hold"]
    assert hold[0]["reason"] == "predicted load position outside the fence"


def _box_around_home(west: float, east: float, south: float, north: float) -> tuple[tuple[float, float], ...]:
    corners = [(west, south), (east, south), (east, north), (west, north)]
    return tuple((float(lat), float(lon)) for lat, lon, _ in
                 (geodetic_from_enu(np.array([e, n, 0.0]), DEFAULT_HOME) for e, n in corners))
