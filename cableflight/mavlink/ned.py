"""The only conversions between the project's frames (W = ENU, B = FLU) and ArduPilot's (NED, FRD).

ENU -> NED swaps x and y and flips z; FLU -> FRD flips y and z. For a rotation R_WB (B in W), the
autopilot's R_NED_FRD = T R_WB F with T the ENU->NED matrix and F the FRD->FLU matrix (both their own
inverse). In Euler angles this comes out as: the same roll (right side down is positive in both), the
pitch negated (nose down is positive in FLU, negative in FRD), yaw_NED = pi/2 - yaw_ENU. The code goes
through rotation matrices and quaternions so that it holds at any attitude, not only small angles.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cableflight.frames import euler_zyx, rotation_zyx

__all__ = [
    "enu_to_ned",
    "euler_enu_flu_from_ned_frd",
    "euler_ned_frd_from_enu_flu",
    "ned_to_enu",
    "quaternion_from_rotation",
    "quaternion_ned_frd_from_enu_flu",
    "rotation_from_quaternion",
]

FloatArray = npt.NDArray[np.float64]
_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # symmetric, its own inverse
_FLU_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v: npt.ArrayLike) -> FloatArray:
    """A vector (position, velocity) from ENU to NED, shape (..., 3)."""
    return np.asarray(np.asarray(v, dtype=float) @ _ENU_NED)


def ned_to_enu(v: npt.ArrayLike) -> FloatArray:
    """A vector from NED to ENU (the same swap)."""
    return np.asarray(np.asarray(v, dtype=float) @ _ENU_NED)


def _ned_frd_rotation(R_WB: FloatArray) -> FloatArray:
    return np.asarray(_ENU_NED @ R_WB @ _FLU_FRD)


def euler_ned_frd_from_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """ZYX Euler angles of the same attitude as ArduPilot sees it (roll, pitch, yaw of FRD in NED)."""
    r, p, y = euler_zyx(_ned_frd_rotation(rotation_zyx(roll, pitch, yaw)))
    return float(r), float(p), float(y)


def euler_enu_flu_from_ned_frd(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """ZYX Euler angles of FLU in ENU from ArduPilot's roll, pitch, yaw."""
    r, p, y = euler_zyx(_ENU_NED @ rotation_zyx(roll, pitch, yaw) @ _FLU_FRD)
    return float(r), float(p), float(y)


def quaternion_from_rotation(R: npt.ArrayLike) -> FloatArray:
    """Unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix (Shepperd's method, stable everywhere)."""
    M = np.asarray(R, dtype=float)
    trace = M[0, 0] + M[1, 1] + M[2, 2]
    candidates = np.array([trace, M[0, 0], M[1, 1], M[2, 2]])
    i = int(np.argmax(candidates))
    if i == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (M[2, 1] - M[1, 2]) / s, (M[0, 2] - M[2, 0]) / s, (M[1, 0] - M[0, 1]) / s])
    elif i == 1:
        s = 2.0 * np.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2])
        q = np.array([(M[2, 1] - M[1, 2]) / s, 0.25 * s, (M[0, 1] + M[1, 0]) / s, (M[0, 2] + M[2, 0]) / s])
    elif i == 2:
        s = 2.0 * np.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2])
        q = np.array([(M[0, 2] - M[2, 0]) / s, (M[0, 1] + M[1, 0]) / s, 0.25 * s, (M[1, 2] + M[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1])
        q = np.array([(M[1, 0] - M[0, 1]) / s, (M[0, 2] + M[2, 0]) / s, (M[1, 2] + M[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def rotation_from_quaternion(q: npt.ArrayLike) -> FloatArray:
    """The rotation matrix of a quaternion [w, x, y, z] (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_ned_frd_from_enu_flu(roll: float, pitch: float, yaw: float) -> FloatArray:
    """SET_ATTITUDE_TARGET's q: the FLU-in-ENU attitude (roll, pitch, yaw) as FRD in NED, [w, x, y, z]."""
    return quaternion_from_rotation(_ned_frd_rotation(rotation_zyx(roll, pitch, yaw)))
