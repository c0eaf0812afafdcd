"""The flight state machine: the paths a flight takes, and invariants over any sequence of events."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.mission.failsafe import Tier, Verdict
from cableflight.mission.states import (
    Action,
    Airborne,
    FlightState,
    LaunchFailed,
    LinkDown,
    LinkUp,
    MissionComplete,
    OperatorResume,
    OperatorStart,
    OperatorStop,
    PreflightResult,
    SafetyVerdict,
    Touchdown,
    VehicleMode,
    may_stream,
    transition,
)

S = FlightState


def _run(*events: object) -> tuple[S, list[tuple[S, tuple[Action, ...], str]]]:
    state, log = S.IDLE, []
    for event in events:
        t = transition(state, event)  # type: ignore[arg-type]
        log.append((t.state, t.actions, t.reason))
        state = t.state
    return state, log


def test_a_mission_from_connection_to_landing() -> None:
    state, log = _run(
        LinkUp(),
        PreflightResult(True),
        OperatorStart(),
        Airborne(),
        VehicleMode("GUIDED", True),
        SafetyVerdict(Verdict(Tier.PREDICT, "late")),
        MissionComplete(),
        Touchdown(),
    )
    assert [s for s, _, _ in log] == [S.CONNECTED, S.READY, S.TAKEOFF, S.ACTIVE, S.ACTIVE, S.ACTIVE, S.LANDING, S.DONE]
    assert log[0][1] == (Action.RUN_PREFLIGHT,) and Action.START_STREAMING in log[3][1]
    assert log[5][1] == (Action.CONTROL_PREDICT,) and log[6][1] == (Action.STOP_STREAMING, Action.MODE_LAND)
    assert state is S.DONE


def test_the_daemon_never_starts_on_its_own() -> None:
    state, _ = _run(LinkUp(), PreflightResult(True), VehicleMode("GUIDED", True))
    assert state is S.READY and not may_stream(state, VehicleMode("GUIDED", True))


def test_a_pilot_switching_out_of_guided_stops_streaming_at_once() -> None:
    state, log = _run(LinkUp(), PreflightResult(True), OperatorStart(), Airborne(), VehicleMode("LOITER", True))
    assert state is S.FAILSAFE and log[-1][1] == (Action.STOP_STREAMING,) and "pilot took over" in log[-1][2]
    assert not may_stream(S.ACTIVE, VehicleMode("LOITER", True))
    assert not may_stream(S.ACTIVE, VehicleMode("GUIDED", False))


def test_link_loss_in_flight_needs_the_operator_to_come_back() -> None:
    state, log = _run(
        LinkUp(), PreflightResult(True), OperatorStart(), Airborne(), LinkDown(), LinkUp(), VehicleMode("GUIDED", True)
    )
    assert state is S.FAILSAFE and Action.STOP_STREAMING in log[4][1]
    state, _ = _run(
        LinkUp(),
        PreflightResult(True),
        OperatorStart(),
        Airborne(),
        LinkDown(),
        LinkUp(),
        OperatorResume(),
        PreflightResult(True),
    )
    assert state is S.READY  # a new preflight, then a new start: never straight back to streaming


def test_failsafe_tiers_leave_active_the_right_way() -> None:
    start = (LinkUp(), PreflightResult(True), OperatorStart(), Airborne())
    for tier, expected, mode in (
        (Tier.HOLD, S.HOLD, Action.MODE_BRAKE),
        (Tier.RETURN, S.RETURNING, Action.MODE_RTL),
        (Tier.LAND, S.LANDING, Action.MODE_LAND),
    ):
        state, log = _run(*start, SafetyVerdict(Verdict(tier, "why")))
        assert state is expected and log[-1][1] == (Action.STOP_STREAMING, mode) and log[-1][2] == "why"
    state, log = _run(*start, SafetyVerdict(Verdict(Tier.LINK_LOST, "silent")))
    assert state is S.FAILSAFE and log[-1][1] == (Action.STOP_STREAMING,)


def test_hold_resumes_only_on_the_operator() -> None:
    state, log = _run(
        LinkUp(),
        PreflightResult(True),
        OperatorStart(),
        Airborne(),
        OperatorStop(),
        SafetyVerdict(Verdict(Tier.NOMINAL, "fine again")),
    )
    assert state is S.HOLD  # feeling better is not a reason to take control again
    state, log = _run(LinkUp(), PreflightResult(True), OperatorStart(), Airborne(), OperatorStop(), OperatorResume())
    assert state is S.ACTIVE and log[-1][1][:2] == (Action.MODE_GUIDED, Action.START_STREAMING)


EVENTS = st.sampled_from(
    [
        LinkUp(),
        LinkDown(),
        PreflightResult(True),
        PreflightResult(False, "x"),
        OperatorStart(),
        Airborne(),
        OperatorStop(),
        OperatorResume(),
        Airborne(),
        LaunchFailed("refused"),
        VehicleMode("GUIDED", True),
        VehicleMode("LOITER", True),
        VehicleMode("GUIDED", False),
        SafetyVerdict(Verdict(Tier.NOMINAL, "ok")),
        SafetyVerdict(Verdict(Tier.NO_SWING_FEEDBACK, "old")),
        SafetyVerdict(Verdict(Tier.HOLD, "swing")),
        SafetyVerdict(Verdict(Tier.RETURN, "battery")),
        SafetyVerdict(Verdict(Tier.LINK_LOST, "silent")),
        MissionComplete(),
        Touchdown(),
    ]
)


@settings(max_examples=300)
@given(st.lists(EVENTS, max_size=40))
def test_invariants_over_any_sequence(events: list[object]) -> None:
    state = S.IDLE  # every start, restarts included, is here
    for event in events:
        t = transition(state, event)  # type: ignore[arg-type]
        # Streaming starts only from an operator command, and only into ACTIVE.
        if Action.START_STREAMING in t.actions:
            assert t.state is S.ACTIVE and (
                isinstance(event, OperatorResume) or (isinstance(event, Airborne) and state is S.TAKEOFF)
            )
        if t.state is S.TAKEOFF and state is not S.TAKEOFF:
            assert isinstance(event, OperatorStart)  # only the operator launches
        # Leaving ACTIVE always stops streaming.
        if state is S.ACTIVE and t.state is not S.ACTIVE:
            assert Action.STOP_STREAMING in t.actions
        # A lost link never leaves us streaming.
        if isinstance(event, LinkDown):
            assert t.state is not S.ACTIVE
        if t.state is not state:
            assert t.reason  # every transition says why
        state = t.state


def test_the_launch_is_the_operators_and_cable_verdicts_wait_for_the_air() -> None:
    state, log = _run(LinkUp(), PreflightResult(True), OperatorStart())
    assert state is S.TAKEOFF and log[-1][1] == (Action.LAUNCH,) and not may_stream(state, VehicleMode("GUIDED", True))
    state, _ = _run(
        LinkUp(),
        PreflightResult(True),
        OperatorStart(),
        SafetyVerdict(Verdict(Tier.HOLD, "swing")),
        VehicleMode("LOITER", True),
    )
    assert state is S.TAKEOFF  # the load lies on the ground; the launch itself is changing modes
    state, log = _run(LinkUp(), PreflightResult(True), OperatorStart(), SafetyVerdict(Verdict(Tier.LAND, "battery")))
    assert state is S.LANDING and Action.MODE_LAND in log[-1][1]
    state, log = _run(LinkUp(), PreflightResult(True), OperatorStart(), LaunchFailed("arming refused"))
    assert state is S.FAILSAFE and "arming refused" in log[-1][2]
