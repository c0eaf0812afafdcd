"""The daemon's parts on their own: the cable feed's bookkeeping, the route, the tension, and the rule that
the flight daemon knows nothing of the simulator."""

from __future__ import annotations

import ast
import asyncio
import math
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import cableflight.daemon
from cableflight.config import Config
from cableflight.daemon.cable_feed import CableFeed, CableView
from cableflight.daemon.flight import Flight
from cableflight.daemon.health import HealthWatch
from cableflight.daemon.operator_commands import OperatorCommands
from cableflight.daemon.preflight import Preflight
from cableflight.daemon.route import Route
from cableflight.daemon.tension import GRAVITY, Tension
from cableflight.estimation.pipeline import CableEstimate
from cableflight.estimation.worker import EstimatorWorker, TimedEstimate
from cableflight.flightlog import FlightLog
from cableflight.mavlink.autopilot import Autopilot
from cableflight.mavlink.telemetry import Telemetry
from cableflight.mission.failsafe import Tier, Verdict, limits_from_config
from cableflight.mission.plan import NAV_LAND, NAV_TAKEOFF, NAV_WAYPOINT, Fence, Mission
from cableflight.mission.states import Event, FlightState, OperatorStart, SafetyVerdict
from cableflight.runtime.sd_notify import Notifier
from cableflight.runtime.sources import EventIntake
from cableflight.sim.dry_run import DEFAULT_HOME, leg_mission, patrol_mission, square_mission

DAEMON_DIR = Path(cableflight.daemon.__file__).parent


def _estimate(phi: float, valid: bool = True, detected: bool = True) -> TimedEstimate:
    return TimedEstimate(CableEstimate(0, phi, 0.0, 0.0, 0.0, 0.0, 0.0, detected, valid, 0, 0), 0)


def test_no_part_of_the_daemon_imports_the_simulator() -> None:
    for path in DAEMON_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.startswith("cableflight.sim") for n in names), f"{path.name} imports {names}"


def test_a_daemon_on_a_replay_loads_no_simulator_module(tmp_path: Path) -> None:
    """Built from config with a non-simulated source, nothing under cableflight.sim is even loaded."""
    script = f"""
import sys
from pathlib import Path
from cableflight.config import Config
from cableflight.daemon import Daemon
config = Config()
config = config.model_copy(update={{"daemon": config.daemon.model_copy(update={{"source": "replay",
                                                                        "replay_file": "x.npz"}})}})
try:
    Daemon(config, state_dir=Path({str(tmp_path)!r}))
except Exception as exc:  # the replay file is not there: the source factory says so
    print(type(exc).__name__)
print(sorted(m for m in sys.modules if m.startswith("cableflight.sim")))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("[]"), out


def test_the_cable_view_counts_estimates_and_keeps_the_newest_valid() -> None:
    view = CableView()
    assert view.take(_estimate(0.1), now=10.0) and view.latest_s == 10.0 and view.valid_since_s == 10.0
    assert view.take(_estimate(0.2), now=10.05) and view.valid_since_s == 10.0  # one unbroken run
    assert not view.take(_estimate(0.3, valid=False), now=10.06)  # not valid: the control never sees it
    assert view.latest is not None and view.latest.estimate.phi_L == 0.2 and view.valid_since_s == math.inf
    assert not view.take(_estimate(math.nan), now=10.07)  # a NaN from the estimator is not valid either
    assert view.running_for_s(10.08) == pytest.approx(0.08)
    assert view.running_for_s(11.0) == 0.0  # nothing for 0.9 s: not running
    assert view.quality() == 1.0
    view.take(_estimate(0.0, valid=False, detected=False), now=10.09)
    assert view.quality() == 4 / 5


def test_the_sustained_angle_ignores_one_estimate_s_spike() -> None:
    view = CableView()
    for k, phi in enumerate([0.1, 0.1, 0.6, 0.1]):
        view.take(_estimate(phi), now=1.0 + 0.01 * k)
    assert view.sustained_angle(1.03) == 0.1


def _telemetry_at(position: tuple[float, float, float]) -> Telemetry:
    tm = Telemetry()
    tm.position_m, tm.attitude_rad, tm.home = np.array(position), np.array([0.0, 0.0, 0.5]), DEFAULT_HOME
    return tm


def test_the_route_flies_the_square_waypoint_by_waypoint_and_ends_at_its_last() -> None:
    tm = _telemetry_at((0.0, 0.0, 5.0))
    route = Route(square_mission(side_m=5.0, height_m=5.0), tm, reached_m=0.3, settled_m_s=0.5, max_lead_m=2.0)
    refs = route.references()
    assert refs is not None and len(refs) == 5  # take-off and the 4 corners; the landing item ends the flying
    route.begin()
    assert route.waypoint == 1 and route.target_m is not None and np.allclose(route.target_m, [5.0, 0.0, 5.0])
    assert np.allclose(route.steer(tm.position_m), [2.0, 0.0, 5.0])  # 2 m ahead along the leg, not the corner
    assert route.target_yaw == 0.5
    moving = np.array([5.0, 0.0, 5.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert route.advance(moving) is None  # at the corner, but not settled
    reached = []
    for corner in refs[1:]:
        x = np.concatenate([corner, np.zeros(6)])
        step = route.advance(x)
        assert step is not None
        reached.append((step.index, step.last))
    assert reached == [(1, False), (2, False), (3, False), (4, True)]


def test_the_route_works_its_points_out_once_for_each_home(monkeypatch: pytest.MonkeyPatch) -> None:
    """The control advances the route every step: the mission's geodesy is not redone each time, only
    when the autopilot's home moves."""
    tm = _telemetry_at((0.0, 0.0, 5.0))
    route = Route(square_mission(side_m=5.0, height_m=5.0), tm, reached_m=0.3, settled_m_s=0.5, max_lead_m=2.0)
    calls = []
    original = Mission.reference_points
    monkeypatch.setattr(Mission, "reference_points", lambda self: calls.append(1) or original(self))
    first = route.references()
    route.begin()
    for _ in range(100):
        route.advance(np.zeros(9))
    assert route.references() is first and len(calls) == 1 and first is not None and not first.flags.writeable
    tm.home = (DEFAULT_HOME[0] + 1e-4, DEFAULT_HOME[1], DEFAULT_HOME[2])  # the autopilot's home moved (11 m)
    moved = route.references()
    assert len(calls) == 2 and moved is not None and np.allclose(moved[:, 1], first[:, 1] - 11.1, atol=0.1)


def test_a_patrol_goes_to_and_fro_and_the_route_flies_it_in_order() -> None:
    """The soak's mission: take-off, `legs` waypoints alternating 15 m east and home, a landing."""
    mission = patrol_mission(5)
    assert [i.command for i in mission.items] == [NAV_TAKEOFF, *[NAV_WAYPOINT] * 5, NAV_LAND]
    route = Route(mission, _telemetry_at((0.0, 0.0, 3.0)), reached_m=0.3, settled_m_s=0.5, max_lead_m=2.0)
    refs = route.references()
    assert refs is not None and np.allclose(refs[1:, 0], [15.0, 0.0, 15.0, 0.0, 15.0], atol=1e-3)
    assert np.allclose(refs[:, 2], 3.0)


def test_the_route_restarts_its_leg_where_the_vehicle_is() -> None:
    tm = _telemetry_at((0.0, 0.0, 4.0))
    route = Route(leg_mission(10.0, 4.0), tm, reached_m=0.3, settled_m_s=0.5, max_lead_m=2.0)
    route.begin()
    tm.position_m = np.array([3.0, 2.0, 4.0])  # pushed off the line during a hold
    route.retarget()
    assert route.leg_start_m is not None and np.allclose(route.leg_start_m, [3.0, 2.0, 4.0])
    assert route.target_m is not None and np.allclose(route.target_m, [10.0, 0.0, 4.0], atol=1e-6)


def test_without_a_mission_the_route_holds_where_the_vehicle_is() -> None:
    tm = _telemetry_at((1.0, 2.0, 3.0))
    route = Route(None, tm, reached_m=0.3, settled_m_s=0.5, max_lead_m=2.0)
    route.begin()
    assert route.references() is None and route.waypoint == 0
    assert route.target_m is not None and np.allclose(route.target_m, [1.0, 2.0, 3.0])
    assert route.advance(np.zeros(9)) is None and route.in_fence(np.array([[1e6, 0.0, 0.0]]))


def test_the_route_s_fence_is_the_mission_s() -> None:
    fence = Fence(circles=((DEFAULT_HOME[:2], 20.0),))
    route = Route(leg_mission(10.0, 4.0, fence=fence), _telemetry_at((0.0, 0.0, 4.0)), 0.3, 0.5, 2.0)
    assert route.has_fence()
    assert route.in_fence(np.array([[10.0, 0.0, 4.0], [0.0, 19.0, 4.0]]))
    assert not route.in_fence(np.array([[10.0, 0.0, 4.0], [0.0, 21.0, 4.0]]))


def test_the_load_cell_is_believed_only_fresh_and_plausible() -> None:
    config = Config()
    config = config.model_copy(update={"daemon": config.daemon.model_copy(
        update={"tension_value_name": "LOADCELL", "tension_max_age_s": 0.5})})
    tension = Tension(config)
    weight = config.cable.load_mass_kg * GRAVITY
    assert tension.now({}, 10.0) == (weight, "config (no load cell reading)")
    assert tension.now({"LOADCELL": (6.0, 9.9)}, 10.0) == (6.0, "load cell")
    assert tension.now({"LOADCELL": (6.0, 9.0)}, 10.0)[1] == "config (load cell stale)"
    assert tension.now({"LOADCELL": (-1.0, 9.9)}, 10.0)[1] == "config (load cell implausible)"  # slack
    assert tension.now({"LOADCELL": (6.0 * weight, 9.9)}, 10.0)[1] == "config (load cell implausible)"  # a snag
    assert Tension(Config()).now({"LOADCELL": (6.0, 9.9)}, 10.0) == (weight, "config")  # no load cell set up


@dataclass
class _ControlState:
    failures_in_row: int = 0
    predicted_load_in_fence: bool = True


class _StillCamera:
    """A camera that reports itself streaming (the event source is a device; only its health is read here)."""

    name = "still"

    def healthy(self) -> bool:
        return True

    def describe(self) -> dict[str, object]:
        return {}


@pytest.fixture
def flight_parts(tmp_path: Path) -> Iterator[tuple[Flight, CableFeed, list[Event]]]:
    config = Config()
    applied: list[Event] = []
    flightlog = FlightLog(tmp_path / "logs")
    flight = Flight(config, None, Autopilot("tcp:127.0.0.1:9"), flightlog, applied.append)
    worker = EstimatorWorker(config)  # never started: the estimator is down
    cable = CableFeed(worker, EventIntake(worker), _StillCamera(), flightlog, quality_window=20)  # type: ignore[arg-type]
    yield flight, cable, applied
    worker.close()
    flightlog.close()


def test_health_says_why_and_tells_the_state_machine_once_per_tier_and_state(
        flight_parts: tuple[Flight, CableFeed, list[Event]]) -> None:
    flight, cable, applied = flight_parts
    control = _ControlState()
    health = HealthWatch(flight, cable, _StillCamera(), control, limits_from_config(flight.config.failsafe),  # type: ignore[arg-type]
                         Notifier())
    health.check(100.0)
    assert health.verdict == Verdict(Tier.HOLD, "estimator down for inf s")  # no estimate ever, the worker down
    health.check(100.1)
    assert len(applied) == 1  # the same tier in the same state: said once
    flight.state = FlightState.ACTIVE
    health.check(100.2)
    assert len(applied) == 2 and applied[-1] == SafetyVerdict(health.verdict)  # a new state hears it again
    control.failures_in_row = 5
    control.predicted_load_in_fence = False
    assert not health.health(100.3).predicted_load_in_fence and health.health(100.3).nmpc_failures_in_row == 5


def test_the_operator_is_told_why_a_start_is_refused(flight_parts: tuple[Flight, CableFeed, list[Event]]) -> None:
    asyncio.run(_operator_start(*flight_parts))


async def _operator_start(flight: Flight, cable: CableFeed, applied: list[Event]) -> None:
    route = Route(None, flight.ap.telemetry, 0.3, 0.5, 2.0)
    limits = limits_from_config(flight.config.failsafe)
    preflight = Preflight(flight, route, cable.view, cable.intake, limits, auto_start=False)
    health = HealthWatch(flight, cable, _StillCamera(), _ControlState(), limits, Notifier())  # type: ignore[arg-type]
    operator = OperatorCommands(flight, preflight, health, route, cable.intake)
    flight.state, preflight.reason = FlightState.CONNECTED, "GUID_TIMEOUT is 10 s, at most 3 s"
    reply = await operator("start")
    assert reply == {"ok": False, "error": "cannot start in state connected (preflight: GUID_TIMEOUT is 10 s, "
                                           "at most 3 s)"} and not applied
    flight.state = FlightState.READY
    assert (await operator("start"))["ok"] is False  # the state machine (here: a list) did not move on
    assert applied == [OperatorStart()]
    status = await operator("status")
    assert status["ok"] and status["state"] == "ready" and status["preflight"].startswith("GUID_TIMEOUT")
    assert status["log_lost"] == 0  # records the flight log's disk refused


def test_a_mode_report_before_the_daemons_own_request_shows_is_not_taken_as_a_pilots_switch(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A resume asks for GUIDED; BRAKE's heartbeat may still arrive after it (1 Hz): that is the old mode on
    its way, not the pilot, until the heartbeat has had time to catch up; then a mode other than the one
    asked is taken as it is, and a disarmed vehicle always is."""
    import cableflight.daemon.vehicle as vehicle_module
    from cableflight.daemon.vehicle import HEARTBEAT_CATCH_UP_S, Vehicle
    from cableflight.mission.states import Action, VehicleMode

    now = [100.0]
    monkeypatch.setattr(vehicle_module.time, "monotonic", lambda: now[0])
    vehicle = Vehicle(None, None, CableView(), 0.2)  # type: ignore[arg-type]  # the watch's judgement alone
    assert not vehicle._catching_up(VehicleMode("BRAKE", True))  # nothing asked: a switch is a switch
    vehicle.request(Action.MODE_GUIDED)
    assert vehicle._catching_up(VehicleMode("BRAKE", True))
    assert not vehicle._catching_up(VehicleMode("BRAKE", False))  # disarmed: never waited for
    assert not vehicle._catching_up(VehicleMode("GUIDED", True))  # the request shows: done waiting
    assert not vehicle._catching_up(VehicleMode("LOITER", True))  # and a switch after it is the pilot's
    vehicle.request(Action.MODE_GUIDED)
    now[0] += HEARTBEAT_CATCH_UP_S + 0.1
    assert not vehicle._catching_up(VehicleMode("BRAKE", True))  # still not GUIDED after the catch-up time
