"""The flight's states and the one pure function that moves between them.

`transition(state, event)` returns the next state, what the runner must do, and why; it never does I/O.
The daemon always starts in IDLE (restart safety: a crash or a systemd restart never resumes streaming),
streams only in ACTIVE and only while the vehicle is in GUIDED and armed (`may_stream`), and leaves ACTIVE
at once when a pilot switches mode. Only an operator command starts, resumes or re-arms the flight.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from cableflight.mission.failsafe import Tier, Verdict

__all__ = [
    "Action",
    "Airborne",
    "Event",
    "FlightState",
    "LaunchFailed",
    "LinkDown",
    "LinkUp",
    "MissionComplete",
    "OperatorResume",
    "OperatorStart",
    "OperatorStop",
    "PreflightResult",
    "SafetyVerdict",
    "Touchdown",
    "Transition",
    "VehicleMode",
    "may_stream",
    "transition",
]


class FlightState(Enum):
    IDLE = "idle"  # no autopilot
    CONNECTED = "connected"  # autopilot alive; preflight not passed
    READY = "ready"  # preflight passed; waiting for the operator
    TAKEOFF = "takeoff"  # the operator started: GUIDED, arm, climb to the mission's first height
    ACTIVE = "active"  # flying the mission: streaming NMPC targets
    HOLD = "hold"  # handed to the autopilot's BRAKE/LOITER; the operator may resume
    RETURNING = "returning"  # autopilot RTL (battery)
    LANDING = "landing"  # autopilot LAND
    DONE = "done"  # mission flown and landed
    FAILSAFE = "failsafe"  # link lost or pilot took over; only the operator brings it back


class Action(Enum):
    START_STREAMING = "start_streaming"
    STOP_STREAMING = "stop_streaming"
    CONTROL_NORMAL = "control_normal"  # NMPC with the cable estimate
    CONTROL_PREDICT = "control_predict"  # NMPC on its own prediction of the cable
    CONTROL_NO_SWING = "control_no_swing"  # hold position, cable taken as hanging
    MODE_GUIDED = "mode_guided"
    MODE_BRAKE = "mode_brake"
    MODE_RTL = "mode_rtl"
    MODE_LAND = "mode_land"
    RUN_PREFLIGHT = "run_preflight"
    LAUNCH = "launch"  # GUIDED, arm and take off (skipped where the vehicle already flies in GUIDED)


@dataclass(frozen=True, slots=True)
class LinkUp:
    pass


@dataclass(frozen=True, slots=True)
class LinkDown:
    pass


@dataclass(frozen=True, slots=True)
class PreflightResult:
    passed: bool
    reason: str = ""


@dataclass(frozen=True, slots=True)
class OperatorStart:
    pass


@dataclass(frozen=True, slots=True)
class Airborne:
    """The launch reached the mission's first height in GUIDED."""


@dataclass(frozen=True, slots=True)
class LaunchFailed:
    reason: str


@dataclass(frozen=True, slots=True)
class OperatorStop:
    pass


@dataclass(frozen=True, slots=True)
class OperatorResume:
    pass


@dataclass(frozen=True, slots=True)
class VehicleMode:
    """The autopilot's heartbeat: its mode name and armed state."""

    mode: str
    armed: bool


@dataclass(frozen=True, slots=True)
class SafetyVerdict:
    verdict: Verdict


@dataclass(frozen=True, slots=True)
class MissionComplete:
    pass


@dataclass(frozen=True, slots=True)
class Touchdown:
    """Landed and disarmed."""


Event = (LinkUp | LinkDown | PreflightResult | OperatorStart | OperatorStop | OperatorResume | VehicleMode
         | SafetyVerdict | MissionComplete | Touchdown | Airborne | LaunchFailed)

_FLYING = frozenset({FlightState.TAKEOFF, FlightState.ACTIVE, FlightState.HOLD, FlightState.RETURNING,
                     FlightState.LANDING})
_CONTROL = {Tier.NOMINAL: Action.CONTROL_NORMAL, Tier.PREDICT: Action.CONTROL_PREDICT,
            Tier.NO_SWING_FEEDBACK: Action.CONTROL_NO_SWING}


@dataclass(frozen=True, slots=True)
class Transition:
    state: FlightState
    actions: tuple[Action, ...] = ()
    reason: str = ""


def may_stream(state: FlightState, vehicle: VehicleMode | None) -> bool:
    """Attitude targets may go out: ACTIVE, and the vehicle is in GUIDED and armed."""
    return state is FlightState.ACTIVE and vehicle is not None and vehicle.mode == "GUIDED" and vehicle.armed


def transition(state: FlightState, event: Event) -> Transition:
    """The next state for `event` in `state` (unchanged, with no actions, when the event does not apply)."""
    if isinstance(event, LinkDown):
        return _link_down(state)
    handler = _HANDLERS.get(state)
    result = handler(event) if handler is not None else None
    return result if result is not None else Transition(state)


def _link_down(state: FlightState) -> Transition:
    if state in _FLYING:
        return Transition(FlightState.FAILSAFE, (Action.STOP_STREAMING,),
                          "link lost: streaming stopped, the autopilot's failsafes act")
    if state in (FlightState.IDLE, FlightState.FAILSAFE):
        return Transition(state)
    return Transition(FlightState.IDLE, (), "link lost")


def _idle(event: Event) -> Transition | None:
    if isinstance(event, LinkUp):
        return Transition(FlightState.CONNECTED, (Action.RUN_PREFLIGHT,), "autopilot connected")
    return None


def _connected(event: Event) -> Transition | None:
    if isinstance(event, PreflightResult):
        if event.passed:
            return Transition(FlightState.READY, (), "preflight passed")
        return Transition(FlightState.CONNECTED, (), f"preflight failed: {event.reason}")
    if isinstance(event, OperatorResume):
        return Transition(FlightState.CONNECTED, (Action.RUN_PREFLIGHT,), "operator asked for a new preflight")
    return None


def _ready(event: Event) -> Transition | None:
    if isinstance(event, OperatorStart):
        return Transition(FlightState.TAKEOFF, (Action.LAUNCH,), "operator start")
    if isinstance(event, PreflightResult) and not event.passed:
        return Transition(FlightState.CONNECTED, (), f"preflight no longer passes: {event.reason}")
    return None


def _takeoff(event: Event) -> Transition | None:
    # Mode changes are the launch's own doing here (the vehicle may sit in LOITER until it sets GUIDED);
    # the launch reports a pilot's interference as LaunchFailed.
    if isinstance(event, Airborne):
        return Transition(FlightState.ACTIVE, (Action.START_STREAMING, Action.CONTROL_NORMAL), "airborne in GUIDED")
    if isinstance(event, LaunchFailed):
        return Transition(FlightState.FAILSAFE, (Action.STOP_STREAMING,), f"launch failed: {event.reason}")
    if isinstance(event, OperatorStop):
        return Transition(FlightState.HOLD, (Action.STOP_STREAMING, Action.MODE_BRAKE), "operator stop")
    # Cable verdicts wait for the air (a load on the ground is not a swing); battery and link do not.
    if isinstance(event, SafetyVerdict) and event.verdict.tier >= Tier.RETURN:
        return _active_verdict(event.verdict)
    return None


def _active(event: Event) -> Transition | None:
    if isinstance(event, VehicleMode) and (event.mode != "GUIDED" or not event.armed):
        why = f"pilot took over: mode {event.mode}" if event.armed else "vehicle disarmed"
        return Transition(FlightState.FAILSAFE, (Action.STOP_STREAMING,), why)
    if isinstance(event, SafetyVerdict):
        return _active_verdict(event.verdict)
    if isinstance(event, OperatorStop):
        return Transition(FlightState.HOLD, (Action.STOP_STREAMING, Action.MODE_BRAKE), "operator stop")
    if isinstance(event, MissionComplete):
        return Transition(FlightState.LANDING, (Action.STOP_STREAMING, Action.MODE_LAND), "mission complete")
    return None


def _active_verdict(verdict: Verdict) -> Transition | None:
    if verdict.tier in _CONTROL:
        return Transition(FlightState.ACTIVE, (_CONTROL[verdict.tier],), verdict.reason)
    if verdict.tier is Tier.HOLD:
        return Transition(FlightState.HOLD, (Action.STOP_STREAMING, Action.MODE_BRAKE), verdict.reason)
    if verdict.tier is Tier.RETURN:
        return Transition(FlightState.RETURNING, (Action.STOP_STREAMING, Action.MODE_RTL), verdict.reason)
    if verdict.tier is Tier.LAND:
        return Transition(FlightState.LANDING, (Action.STOP_STREAMING, Action.MODE_LAND), verdict.reason)
    return Transition(FlightState.FAILSAFE, (Action.STOP_STREAMING,), verdict.reason)  # LINK_LOST


def _hold(event: Event) -> Transition | None:
    if isinstance(event, OperatorResume):
        return Transition(FlightState.ACTIVE, (Action.MODE_GUIDED, Action.START_STREAMING, Action.CONTROL_NORMAL),
                          "operator resume")
    if isinstance(event, SafetyVerdict) and event.verdict.tier in (Tier.RETURN, Tier.LAND):
        return _active_verdict(event.verdict)
    return _landing_or_touchdown(event)


def _returning(event: Event) -> Transition | None:
    if isinstance(event, SafetyVerdict) and event.verdict.tier is Tier.LAND:
        return Transition(FlightState.LANDING, (Action.MODE_LAND,), event.verdict.reason)
    return _landing_or_touchdown(event)


def _landing_or_touchdown(event: Event) -> Transition | None:
    if isinstance(event, Touchdown):
        return Transition(FlightState.DONE, (), "landed and disarmed")
    return None


def _failsafe(event: Event) -> Transition | None:
    if isinstance(event, OperatorResume):
        return Transition(FlightState.CONNECTED, (Action.RUN_PREFLIGHT,), "operator resume after failsafe")
    return None


def _done(event: Event) -> Transition | None:
    if isinstance(event, OperatorResume):
        return Transition(FlightState.CONNECTED, (Action.RUN_PREFLIGHT,), "operator asked for a new flight")
    return None


_HANDLERS = {
    FlightState.IDLE: _idle, FlightState.CONNECTED: _connected, FlightState.READY: _ready,
    FlightState.TAKEOFF: _takeoff, FlightState.ACTIVE: _active, FlightState.HOLD: _hold,
    FlightState.RETURNING: _returning,
    FlightState.LANDING: _landing_or_touchdown, FlightState.FAILSAFE: _failsafe, FlightState.DONE: _done,
}
