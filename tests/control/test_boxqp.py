"""The box-constrained QP against OSQP on random problems, and its edge cases."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.control.boxqp import _osqp_fallback, solve_box_qp


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 30), seed=st.integers(0, 2**31 - 1), conditioning=st.sampled_from([0.01, 1.0, 100.0]))
def test_active_set_meets_the_kkt_conditions(n: int, seed: int, conditioning: float) -> None:
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    H = M @ M.T + conditioning * np.eye(n)
    g = 5.0 * rng.standard_normal(n)
    lb, ub = -rng.random(n), rng.random(n)
    result = solve_box_qp(H, g, lb, ub)
    assert result.ok
    x = result.x
    assert np.all(x >= lb - 1e-12) and np.all(x <= ub + 1e-12)
    grad = H @ x + g
    free = (x > lb + 1e-9) & (x < ub - 1e-9)
    scale = 1.0 + np.abs(g).max()
    np.testing.assert_allclose(grad[free], 0.0, atol=1e-8 * scale)
    assert np.all(grad[np.isclose(x, lb) & ~np.isclose(x, ub)] >= -1e-8 * scale)  # pushing into the lower bound
    assert np.all(grad[np.isclose(x, ub) & ~np.isclose(x, lb)] <= 1e-8 * scale)
    reference = _osqp_fallback(H, g, lb, ub)
    f = lambda v: 0.5 * v @ H @ v + g @ v  # noqa: E731
    assert f(x) <= f(reference.x) + 1e-7 * scale


def test_unconstrained_minimum_inside_the_box_is_returned_exactly() -> None:
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    g = np.array([-1.0, 0.2])
    result = solve_box_qp(H, g, np.full(2, -10.0), np.full(2, 10.0))
    np.testing.assert_allclose(result.x, np.linalg.solve(H, -g), atol=1e-14)
    assert result.method == "unconstrained" and result.iterations == 1


def test_non_finite_or_indefinite_problems_fail_instead_of_answering() -> None:
    H, g = np.eye(2), np.array([np.nan, 0.0])
    assert not solve_box_qp(H, g, -np.ones(2), np.ones(2)).ok
    indefinite = np.array([[1.0, 0.0], [0.0, -1.0]])
    result = solve_box_qp(indefinite, np.zeros(2), -np.ones(2), np.ones(2))
    assert not result.ok and np.all(np.isnan(result.x))
