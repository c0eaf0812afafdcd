"""The frame boundary: ENU/FLU <-> NED/FRD, quaternions, on fixed cases and random attitudes."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from cableflight.frames import rotation_zyx
from cableflight.mavlink.ned import (
    enu_to_ned,
    euler_enu_flu_from_ned_frd,
    euler_ned_frd_from_enu_flu,
    ned_to_enu,
    quaternion_from_rotation,
    quaternion_ned_frd_from_enu_flu,
    rotation_from_quaternion,
)

angles = st.tuples(st.floats(-1.4, 1.4), st.floats(-1.4, 1.4), st.floats(-3.1, 3.1))


def test_vectors_swap_east_north_and_flip_up() -> None:
    np.testing.assert_array_equal(enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])


def test_sign_conventions_of_each_axis() -> None:
    # Facing east in ENU is yaw 0; in NED that heading is 90 deg.
    assert np.allclose(euler_ned_frd_from_enu_flu(0.0, 0.0, 0.0), (0.0, 0.0, np.pi / 2))
    assert np.allclose(euler_ned_frd_from_enu_flu(0.0, 0.0, np.pi / 2), (0.0, 0.0, 0.0))  # north
    # FLU pitch +: nose down; FRD pitch +: nose up. FLU roll +: right side down, as FRD roll +.
    assert np.allclose(euler_ned_frd_from_enu_flu(0.0, 0.1, np.pi / 2), (0.0, -0.1, 0.0))
    assert np.allclose(euler_ned_frd_from_enu_flu(0.1, 0.0, np.pi / 2), (0.1, 0.0, 0.0))


@given(angles)
def test_euler_round_trip(a: tuple[float, float, float]) -> None:
    back = euler_enu_flu_from_ned_frd(*euler_ned_frd_from_enu_flu(*a))
    np.testing.assert_allclose(rotation_zyx(*back), rotation_zyx(*a), atol=1e-9)


@given(angles)
def test_quaternion_round_trip_and_unit(a: tuple[float, float, float]) -> None:
    R = rotation_zyx(*a)
    q = quaternion_from_rotation(R)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12 and q[0] >= 0.0
    np.testing.assert_allclose(rotation_from_quaternion(q), R, atol=1e-9)


@given(angles)
def test_attitude_target_quaternion_is_the_ned_frd_attitude(a: tuple[float, float, float]) -> None:
    q = quaternion_ned_frd_from_enu_flu(*a)
    roll, pitch, yaw = euler_ned_frd_from_enu_flu(*a)
    np.testing.assert_allclose(rotation_from_quaternion(q), rotation_zyx(roll, pitch, yaw), atol=1e-9)
    # The thrust axis: FLU +z in ENU is FRD -z in NED.
    thrust_enu = rotation_zyx(*a)[:, 2]
    np.testing.assert_allclose(enu_to_ned(thrust_enu), -rotation_from_quaternion(q)[:, 2], atol=1e-9)
