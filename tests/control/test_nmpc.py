"""The OCP's back-ends: bounds respected, RTI iterated to IPOPT's solution, failures reported, not sent."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cableflight.control.model import IU_YAW, hover_state
from cableflight.control.nmpc import CondensedRti, HpipmRti, IpoptNmpc, SolverOptions, make_nmpc
from cableflight.control.ocp import OcpSpec

from .conftest import LOAD_TENSION_N, swing_state

REF = hover_state([5.0, 0.0, 10.0])


@pytest.fixture(scope="module")
def controllers(spec: OcpSpec, interpreted: SolverOptions) -> dict[str, CondensedRti | HpipmRti | IpoptNmpc]:
    return {name: make_nmpc(name, spec, interpreted) for name in ("rti", "rti-hpipm", "ipopt")}  # type: ignore[misc]


def _within_bounds(spec: OcpSpec, inputs: np.ndarray) -> bool:
    low, high = np.asarray(spec.input_min) - 1e-7, np.asarray(spec.input_max) + 1e-7
    # REF's heading is 0: the yaw target keeps within max_yaw_offset_rad of it.
    yaw_off = np.abs(inputs[:, IU_YAW] * spec.params.gain_yaw - REF[8])
    return bool(np.all(inputs >= low) and np.all(inputs <= high) and np.all(yaw_off <= spec.max_yaw_offset_rad + 1e-7))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    offset=st.tuples(*[st.floats(-8.0, 8.0)] * 3),
    velocity=st.tuples(*[st.floats(-2.0, 2.0)] * 3),
    attitude=st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-1.0, 1.0)),
    # Swings the daemon flies with (its failsafe holds at 30 deg): up to 0.35 rad and 0.5 rad/s. From 0.5 rad
    # with 1 rad/s (a 46 deg swing) a cold RTI's linearised horizon passes 80 deg and is refused as diverged.
    cable=st.tuples(st.floats(-0.35, 0.35), st.floats(-0.35, 0.35), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)),
)
def test_every_backend_respects_the_input_bounds(controllers: dict[str, CondensedRti | HpipmRti | IpoptNmpc],
                                                spec: OcpSpec, offset: tuple[float, ...], velocity: tuple[float, ...],
                                                attitude: tuple[float, ...], cable: tuple[float, ...]) -> None:
    x = np.concatenate([REF[:3] + np.asarray(offset), velocity, attitude, cable])
    for name, ctl in controllers.items():
        ctl.reset()
        result = ctl.solve(x, REF, LOAD_TENSION_N, 0.0)
        assert result.ok, (name, result.status)
        assert _within_bounds(spec, result.inputs), name
        np.testing.assert_allclose(result.states[0], x, atol=1e-8, err_msg=name)


@pytest.mark.parametrize("backend", ["rti", "rti-hpipm"])
def test_rti_iterated_converges_to_the_ipopt_solution(spec: OcpSpec, backend: str) -> None:
    x = swing_state(theta_deg=10.0)
    reference = IpoptNmpc(spec, SolverOptions(compile=False)).solve(x, REF, LOAD_TENSION_N, 0.0)
    assert reference.ok, reference.status
    rti = make_nmpc(backend, spec, SolverOptions(compile=False, sqp_iterations=25))
    result = rti.solve(x, REF, LOAD_TENSION_N, 0.0)
    assert result.ok, result.status
    np.testing.assert_allclose(result.inputs, reference.inputs, atol=1e-5)
    np.testing.assert_allclose(result.states, reference.states, atol=1e-5)
    assert result.cost == pytest.approx(reference.cost, rel=1e-6)


def test_one_rti_step_from_a_warm_start_is_close_to_converged(spec: OcpSpec, interpreted: SolverOptions) -> None:
    # RTI's premise: after a few control steps from the same state, one Gauss-Newton step per call tracks
    # the NLP's solution.
    x = swing_state(theta_deg=10.0)
    rti = CondensedRti(spec, interpreted)
    for _ in range(5):
        result = rti.solve(x, REF, LOAD_TENSION_N, 0.0)
    reference = IpoptNmpc(spec, interpreted).solve(x, REF, LOAD_TENSION_N, 0.0)
    np.testing.assert_allclose(result.u, reference.u, atol=1e-4)


def test_a_prepared_rti_step_answers_exactly_as_an_unprepared_one(spec: OcpSpec, interpreted: SolverOptions) -> None:
    # The preparation phase does ahead all that does not depend on the measured state; the measured state
    # enters the condensed QP linearly, so the answer is the same step, whether prepared or not, and with
    # bounds binding (a 5 m step saturates the tilt) as well as without.
    prepared, inline = CondensedRti(spec, interpreted), CondensedRti(spec, interpreted)
    prepared.prepare(LOAD_TENSION_N, 0.01)  # no solution yet: nothing to prepare from
    saturated = 0
    for k in range(12):
        x = swing_state(phi_deg=4.0 * np.sin(k / 3), theta_deg=6.0 * np.cos(k / 4))
        x[0] = 0.1 * k  # the vehicle moves between steps: x_init is not what the preparation assumed
        a = prepared.solve(x, REF, LOAD_TENSION_N, 0.01)
        b = inline.solve(x, REF, LOAD_TENSION_N, 0.01)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.inputs, b.inputs, atol=1e-9)
        np.testing.assert_allclose(a.states, b.states, atol=1e-9)
        saturated += bool(np.any(np.isclose(np.abs(a.inputs[:, :2]), spec.input_max[:2])))
        prepared.prepare(LOAD_TENSION_N, 0.01)
    assert saturated  # the active-set path was exercised too


def test_a_preparation_for_another_time_or_tension_is_not_used(spec: OcpSpec, interpreted: SolverOptions) -> None:
    x = swing_state(theta_deg=5.0)
    prepared, inline = CondensedRti(spec, interpreted), CondensedRti(spec, interpreted)
    for rti in (prepared, inline):
        rti.solve(x, REF, LOAD_TENSION_N, 0.0)
    prepared.prepare(LOAD_TENSION_N, 0.01)  # for a step 10 ms on; it comes 60 ms on at a new tension
    a = prepared.solve(x, REF, 1.1 * LOAD_TENSION_N, 0.06)
    b = inline.solve(x, REF, 1.1 * LOAD_TENSION_N, 0.06)
    np.testing.assert_allclose(a.inputs, b.inputs, atol=1e-9)


def test_the_cable_bound_holds_over_the_horizon(spec: OcpSpec, interpreted: SolverOptions) -> None:
    bounded = replace(spec, max_cable_angle_rad=np.radians(12.0))
    x = swing_state(theta_deg=8.0)
    for backend in ("rti-hpipm", "ipopt"):
        ctl = make_nmpc(backend, bounded, replace(interpreted, sqp_iterations=10))
        result = ctl.solve(x, REF, LOAD_TENSION_N, 0.0)
        assert result.ok, (backend, result.status)
        assert np.abs(result.states[1:, 9:11]).max() <= np.radians(12.0) + 1e-6, backend
    free = IpoptNmpc(spec, interpreted).solve(x, REF, LOAD_TENSION_N, 0.0)
    assert np.abs(free.states[:, 9:11]).max() > np.radians(12.0)  # the bound was binding, not vacuous
    with pytest.raises(ValueError, match="rti-hpipm"):
        CondensedRti(bounded, interpreted)


@pytest.mark.parametrize("backend", ["rti", "rti-hpipm", "ipopt"])
def test_a_state_the_ocp_cannot_start_from_is_a_failed_result(spec: OcpSpec, interpreted: SolverOptions,
                                                              backend: str) -> None:
    ctl = make_nmpc(backend, spec, interpreted)
    for bad in (np.full(13, np.nan), swing_state(phi_deg=85.0)):
        result = ctl.solve(bad, REF, LOAD_TENSION_N, 0.0)
        assert not result.ok and result.status == "bad_initial_state"
    with pytest.raises(ValueError, match="shape"):
        ctl.solve(np.zeros(12), REF, LOAD_TENSION_N, 0.0)
    assert ctl.solve(swing_state(), REF, LOAD_TENSION_N, 0.0).ok  # and it recovers at once


def test_unknown_backend_is_named() -> None:
    with pytest.raises(ValueError, match="unknown NMPC back-end 'acado'"):
        make_nmpc("acado", None)  # type: ignore[arg-type]


def test_compiled_functions_are_cached_and_equal(spec: OcpSpec, tmp_path: object) -> None:
    small = replace(spec, intervals=4, dt_s=0.5)
    options = SolverOptions(compile=True, cache_dir=tmp_path)  # type: ignore[arg-type]
    x = swing_state(theta_deg=10.0)
    first = CondensedRti(small, options).solve(x, REF, LOAD_TENSION_N, 0.0)
    libraries = sorted(p.name for p in tmp_path.iterdir())  # type: ignore[attr-defined]
    assert len(libraries) == 1 and libraries[0].endswith(".so")
    again = CondensedRti(small, options).solve(x, REF, LOAD_TENSION_N, 0.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == libraries  # type: ignore[attr-defined]
    interpreted = CondensedRti(small, SolverOptions(compile=False)).solve(x, REF, LOAD_TENSION_N, 0.0)
    np.testing.assert_allclose(first.inputs, interpreted.inputs, atol=1e-10)
    np.testing.assert_allclose(again.inputs, interpreted.inputs, atol=1e-10)
