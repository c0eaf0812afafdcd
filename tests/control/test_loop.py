"""The control step: NMPC on the estimate, on its own prediction, without swing feedback, and the fallback."""

from __future__ import annotations

import numpy as np

from cableflight.control.loop import ControlLoop
from cableflight.control.nmpc import SolverOptions, make_nmpc
from cableflight.control.ocp import OcpSpec
from cableflight.mission.states import Action

from .conftest import LOAD_TENSION_N

TARGET = np.array([5.0, 0.0, 10.0])
VEHICLE = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
SWING = np.array([0.0, np.radians(10.0), 0.0, 0.2])


def _loop(spec: OcpSpec, deadline_s: float = 1.0) -> ControlLoop:
    return ControlLoop(make_nmpc("rti", spec, SolverOptions(compile=False)), deadline_s)


def test_nominal_steps_use_the_estimate(spec: OcpSpec) -> None:
    loop = _loop(spec)
    out = loop.step(0.0, VEHICLE, SWING, Action.CONTROL_NORMAL, TARGET, 0.0, LOAD_TENSION_N)
    assert out.source == "nmpc" and out.failures_in_row == 0
    np.testing.assert_array_equal(out.cable_used, SWING)
    assert out.u[1] > 0.05  # pitches forward (FLU +) towards the target 5 m east


def test_a_gap_uses_the_nmpcs_own_prediction(spec: OcpSpec) -> None:
    loop = _loop(spec)
    loop.step(0.0, VEHICLE, SWING, Action.CONTROL_NORMAL, TARGET, 0.0, LOAD_TENSION_N)
    out = loop.step(0.05, VEHICLE, None, Action.CONTROL_PREDICT, TARGET, 0.0, LOAD_TENSION_N)
    assert out.source == "nmpc"
    assert out.cable_used[1] > np.radians(8.0)  # still swinging as predicted, not taken as hanging
    none = loop.step(0.1, VEHICLE, SWING, Action.CONTROL_NO_SWING, TARGET, 0.0, LOAD_TENSION_N)
    np.testing.assert_array_equal(none.cable_used, 0.0)


def test_failures_and_overruns_fall_back_and_are_counted(spec: OcpSpec) -> None:
    loop = _loop(spec)
    bad = VEHICLE.copy()
    bad[0] = np.nan
    for k in range(1, 4):
        out = loop.step(0.02 * k, bad, SWING, Action.CONTROL_NORMAL, TARGET, 0.0, LOAD_TENSION_N)
        assert out.source == "fallback" and out.failures_in_row == k and np.all(np.isfinite(out.u))
    ok = loop.step(0.1, VEHICLE, SWING, Action.CONTROL_NORMAL, TARGET, 0.0, LOAD_TENSION_N)
    assert ok.source == "nmpc" and ok.failures_in_row == 0
    strict = _loop(spec, deadline_s=1e-9)  # no solve is that fast
    late = strict.step(0.0, VEHICLE, SWING, Action.CONTROL_NORMAL, TARGET, 0.0, LOAD_TENSION_N)
    assert late.source == "fallback" and late.status.startswith("late")
    assert late.u[1] > 0.0  # the fallback also heads for the target
