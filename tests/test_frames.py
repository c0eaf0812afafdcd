from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.frames import (
    cable_angles,
    cable_jacobian,
    cable_rates,
    cable_state,
    cable_vector,
    euler_zyx,
    rotation_zyx,
)

angle = st.floats(-1.4, 1.4)


@settings(max_examples=100, deadline=None)
@given(angle, angle, st.floats(-3, 3), st.floats(-3, 3))
def test_eq2_eq3_round_trip(phi: float, theta: float, phi_dot: float, theta_dot: float) -> None:
    n = cable_vector(phi, theta)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    back = cable_angles(n)
    assert float(back[0]) == pytest.approx(phi, abs=1e-9)
    assert float(back[1]) == pytest.approx(theta, abs=1e-9)
    n_dot = cable_jacobian(phi, theta) @ np.array([phi_dot, theta_dot])
    rates = cable_rates(n, n_dot)
    assert float(rates[0]) == pytest.approx(phi_dot, abs=1e-8)
    assert float(rates[1]) == pytest.approx(theta_dot, abs=1e-8)
    assert cable_state(n, n_dot) == pytest.approx((phi, theta, phi_dot, theta_dot), abs=1e-8)


def test_eq2_matches_the_papers_closed_form_and_hangs_down() -> None:
    np.testing.assert_allclose(cable_vector(0.0, 0.0), [0, 0, -1])
    phi, theta = 0.2, -0.3
    expected = [-np.sin(theta) * np.cos(phi), np.sin(phi), -np.cos(theta) * np.cos(phi)]
    np.testing.assert_allclose(cable_vector(phi, theta), expected)
    # A positive theta_L (rotation about +y of W) swings the load towards -x.
    assert cable_vector(0.0, 0.1)[0] < 0


@settings(max_examples=100, deadline=None)
@given(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_zyx_euler_round_trip(roll: float, pitch: float, yaw: float) -> None:
    R = rotation_zyx(roll, pitch, yaw)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(euler_zyx(R), (roll, pitch, yaw), atol=1e-9)
