from __future__ import annotations

import numpy as np
import pytest

from cableflight.estimation.bezier import BezierSettings, BezierSmoother, bernstein_matrix, difference_matrices


def _data(n: int = 100, period_us: int = 5000) -> tuple[np.ndarray, np.ndarray, int]:
    t = np.arange(n, dtype=np.int64) * period_us
    ts = t / 1e6
    uv = np.column_stack([150 + 40 * np.sin(2.4 * ts), 120 + 25 * np.cos(2.4 * ts)])
    return t, uv, int(t[-1]) + 2000


def _loose(order: int = 3) -> BezierSmoother:
    return BezierSmoother(BezierSettings(order, 0.25, 1e6, 1e9))


def test_bernstein_rows_sum_to_one_and_differences_shape() -> None:
    B = bernstein_matrix(np.linspace(0, 1, 11), 4)
    np.testing.assert_allclose(B.sum(axis=1), 1.0)
    d1, d2 = difference_matrices(4)
    assert d1.shape == (4, 5) and d2.shape == (3, 5)


@pytest.mark.parametrize("order", [2, 3, 5, 12])
def test_fit_rows_are_the_bernstein_polynomials_and_weights_halve_per_half_life(order: int) -> None:
    t, uv, now = _data()
    smoother = BezierSmoother(BezierSettings(order, 0.25, 1e6, 1e9))
    B, w, _, span, _ = smoother.problem(t, uv, now)
    tau = (t - t[0]) / (now - t[0])
    # The change of basis from powers loses a few digits at high order (2.5e-12 at 12): far below pixels.
    np.testing.assert_allclose(B, bernstein_matrix(tau, order), atol=1e-10)
    assert span == pytest.approx((now - t[0]) / 1e6)
    assert w[-1] == pytest.approx(0.5 ** ((now - t[-1]) / 0.25e6))
    assert w[0] / w[50] == pytest.approx(0.5 ** ((t[50] - t[0]) / 0.25e6))


def test_unconstrained_fit_equals_weighted_least_squares() -> None:
    t, uv, now = _data()
    smoother = _loose()
    fit = smoother.fit(t, uv, now)
    B, w, centred, span, origin = smoother.problem(t, uv, now)
    sw = np.sqrt(w)[:, None]
    cp, *_ = np.linalg.lstsq(sw * B, sw * centred, rcond=None)
    cp = cp + origin
    np.testing.assert_allclose(fit.control_points, cp, atol=1e-4)
    assert fit.u == pytest.approx(cp[-1, 0], abs=1e-4)
    assert fit.u_dot == pytest.approx(3 * (cp[-1, 0] - cp[-2, 0]) / span, abs=1e-2)


def test_curve_tracks_a_smooth_trajectory_and_its_rate() -> None:
    t, uv, now = _data()
    fit = _loose(4).fit(t, uv, now)
    ts = now / 1e6
    assert fit.u == pytest.approx(150 + 40 * np.sin(2.4 * ts), abs=0.2)
    assert fit.v == pytest.approx(120 + 25 * np.cos(2.4 * ts), abs=0.2)
    assert fit.u_dot == pytest.approx(96 * np.cos(2.4 * ts), abs=3.0)
    assert fit.v_dot == pytest.approx(-60 * np.sin(2.4 * ts), abs=3.0)


def test_speed_and_acceleration_bounds_of_eq8_hold() -> None:
    t, uv, now = _data()
    uv = uv.copy()
    uv[-10:, 0] += 60.0  # a jump the bounds must not follow
    settings = BezierSettings(3, 0.25, max_speed_px_s=50.0, max_accel_px_s2=400.0)
    fit = BezierSmoother(settings).fit(t, uv, now)
    span = (now - t[0]) / 1e6
    d1, d2 = difference_matrices(3)
    speed = 3 * (d1 @ fit.control_points) / span
    accel = 3 * 2 * (d2 @ fit.control_points) / span**2
    assert np.abs(speed).max() <= 50.0 * (1 + 1e-3)
    assert np.abs(accel).max() <= 400.0 * (1 + 1e-3)
    assert abs(fit.u_dot) <= 50.0 * (1 + 1e-3)


def test_warm_updates_agree_with_a_fresh_problem() -> None:
    t, uv, now = _data()
    warm = _loose()
    for k in range(10, 100, 7):
        warm.fit(t[:k], uv[:k], int(t[k - 1]) + 1000)
    a = warm.fit(t, uv, now)
    b = _loose().fit(t, uv, now)
    np.testing.assert_allclose(a.control_points, b.control_points, atol=1e-4)


def test_too_few_points_is_an_error() -> None:
    t, uv, now = _data(3)
    with pytest.raises(ValueError, match="need more than 3 measurements"):
        _loose().fit(t, uv, now)


def test_inactive_bounds_shortcut_equals_the_osqp_solution() -> None:
    """With no bound binding, the closed-form least squares is returned; OSQP must agree with it."""
    t, uv, now = _data()
    smoother = BezierSmoother(BezierSettings(3, 0.25, 500.0, 1500.0))
    fit = smoother.fit(t, uv, now)
    assert fit.status == "solved (bounds inactive)"
    B, w, centred, span, origin = smoother.problem(t, uv, now)
    H = B.T @ (w[:, None] * B)
    P = np.kron(np.eye(2), 2.0 * H)
    q = (-2.0 * ((w[:, None] * B).T @ centred)).T.ravel()
    x, status = smoother._solve(P, q, smoother._bounds(span))
    assert status == "solved"
    np.testing.assert_allclose(x.reshape(2, 4).T + origin, fit.control_points, atol=1e-3)


def test_a_low_quality_detection_counts_less() -> None:
    t, uv, now = _data()
    bad = uv.copy()
    bad[-5] += 30.0  # one detection 30 px off
    quality = np.ones(t.shape[0])
    clean = _loose().fit(t, uv, now)
    trusted = _loose().fit(t, bad, now, quality)
    quality[-5] = 0.05
    doubted = _loose().fit(t, bad, now, quality)
    assert abs(doubted.u - clean.u) < 0.2 * abs(trusted.u - clean.u)


def test_huber_weights_cap_an_outliers_pull() -> None:
    t, uv, now = _data()
    bad = uv.copy()
    bad[-8:-4, 1] -= 40.0  # a short excursion along the line, as a ground texture visitor makes
    clean = _loose().fit(t, uv, now)
    plain = _loose().fit(t, bad, now)
    robust = BezierSmoother(BezierSettings(3, 0.25, 1e6, 1e9, huber_px=6.0)).fit(t, bad, now)
    assert abs(robust.v - clean.v) < 0.3 * abs(plain.v - clean.v)
    # On clean data the robust fit is the plain one.
    same = BezierSmoother(BezierSettings(3, 0.25, 1e6, 1e9, huber_px=6.0)).fit(t, uv, now)
    assert same.v == pytest.approx(clean.v, abs=1e-6)
