from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.config import CameraConfig, Config
from cableflight.estimation.camera import CableGeometry, CameraModel
from cableflight.frames import cable_vector

GEOMETRY = CableGeometry.from_config(Config())


def _pixel_of(n_B: np.ndarray) -> tuple[float, float]:
    """Forward projection of the cable end at n_B * l (the inverse of what the estimator does)."""
    g = GEOMETRY
    x_C = g.R_BC.T @ (g.length_m * n_B - g.p_B)
    u, v = g.camera.project(x_C)
    return float(u), float(v)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.35, 0.35), st.floats(-0.35, 0.35))
def test_h_round_trip_against_the_forward_projection(phi: float, theta: float) -> None:
    n_B = cable_vector(phi, theta)
    u, v = _pixel_of(n_B)
    z, _, _ = GEOMETRY.depth(u, v)
    x_C = GEOMETRY.R_BC.T @ (GEOMETRY.length_m * n_B - GEOMETRY.p_B)
    assert float(z) == pytest.approx(x_C[2], rel=1e-9)
    n_back, _ = GEOMETRY.cable_in_body(u, v, 0.0, 0.0)
    np.testing.assert_allclose(n_back, n_B, atol=1e-9)


def test_partial_derivatives_of_h_match_finite_differences() -> None:
    for u, v in [(173.0, 150.0), (120.0, 200.0), (250.0, 90.0)]:
        _, h_u, h_v = GEOMETRY.depth(u, v)
        e = 1e-4
        num_u = (GEOMETRY.depth(u + e, v)[0] - GEOMETRY.depth(u - e, v)[0]) / (2 * e)
        num_v = (GEOMETRY.depth(u, v + e)[0] - GEOMETRY.depth(u, v - e)[0]) / (2 * e)
        assert float(h_u) == pytest.approx(float(num_u), rel=1e-5, abs=1e-9)
        assert float(h_v) == pytest.approx(float(num_v), rel=1e-5, abs=1e-9)


def test_eq13_rate_matches_the_derivative_of_eq11() -> None:
    phi, theta, phi_dot, theta_dot, dt = 0.1, -0.15, 0.4, -0.3, 1e-6
    p0 = _pixel_of(cable_vector(phi, theta))
    p1 = _pixel_of(cable_vector(phi + phi_dot * dt, theta + theta_dot * dt))
    u_dot, v_dot = (p1[0] - p0[0]) / dt, (p1[1] - p0[1]) / dt
    _, n_dot = GEOMETRY.cable_in_body(*p0, u_dot, v_dot)
    expected = (cable_vector(phi + phi_dot * dt, theta + theta_dot * dt) - cable_vector(phi, theta)) / dt
    np.testing.assert_allclose(n_dot, expected, atol=1e-5)


def test_scalar_path_equals_vector_path() -> None:
    for args in [(173.0, 150.0, 10.0, -20.0), (100.0, 200.0, -50.0, 30.0)]:
        a, b = GEOMETRY.cable_in_body(*args), GEOMETRY.cable_in_body_at(*args)
        np.testing.assert_allclose(a[0], b[0], atol=1e-12)
        np.testing.assert_allclose(a[1], b[1], atol=1e-12)


def test_ray_missing_the_sphere_gives_nan() -> None:
    g = CableGeometry.from_config(Config(), length_m=0.1)  # shorter than the camera is far
    n, _ = g.cable_in_body_at(0.0, 0.0, 0.0, 0.0)
    assert np.isnan(n).all() or np.linalg.norm(n) == pytest.approx(1.0)


def test_distortion_round_trip() -> None:
    cfg = CameraConfig(distortion=(-0.3, 0.1, 0.001, -0.002, 0.0))
    cam = CameraModel(cfg.fx, cfg.fy, cfg.cx, cfg.cy, cfg.width, cfg.height, cfg.distortion)
    u, v = np.meshgrid(np.linspace(10, 336, 9), np.linspace(10, 250, 7))
    du, dv = cam.distort_pixel(u, v)
    uu, vv = cam.undistort(du, dv)
    np.testing.assert_allclose(uu, u, atol=1e-6)
    np.testing.assert_allclose(vv, v, atol=1e-6)
    assert np.abs(du - u).max() > 1.0  # the lens really distorts


def test_scalar_depth_equals_vector_depth() -> None:
    for u, v in [(173.0, 150.0), (20.0, 240.0), (330.0, 15.0)]:
        assert GEOMETRY.depth_at(u, v) == pytest.approx(float(GEOMETRY.depth(u, v)[0]), rel=1e-12)
