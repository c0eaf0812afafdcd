"""Frames and the cable angles of the paper (Eq. 2-3). W is z-up (ENU), B is FLU, as REP 103.

Everything here is vectorised over leading dimensions; ArduPilot's NED/FRD appear only in mavlink/.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = [
    "GRAVITY_M_S2",
    "cable_angles",
    "cable_jacobian",
    "cable_rates",
    "cable_state",
    "cable_vector",
    "euler_zyx",
    "rotation_zyx",
    "skew",
]

FloatArray = npt.NDArray[np.float64]
GRAVITY_M_S2 = 9.80665  # standard gravity; W's z points up, so gravity is -GRAVITY_M_S2 e_z


def rotation_zyx(roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike) -> FloatArray:
    """R_WB = Rz(yaw) Ry(pitch) Rx(roll), shape (..., 3, 3)."""
    r, p, y = (np.asarray(a, dtype=float) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((*np.broadcast(r, p, y).shape, 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def euler_zyx(R: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    M = np.asarray(R, dtype=float)
    roll = np.arctan2(M[..., 2, 1], M[..., 2, 2])
    pitch = np.arcsin(np.clip(-M[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    return roll, pitch, yaw


def skew(w: npt.ArrayLike) -> FloatArray:
    """The cross-product matrix [w]x, shape (..., 3, 3)."""
    v = np.asarray(w, dtype=float)
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def cable_vector(phi_L: npt.ArrayLike, theta_L: npt.ArrayLike) -> FloatArray:
    """Eq. 2: n = Ry(theta_L) Rx(phi_L) [0, 0, -1], shape (..., 3)."""
    ph, th = np.asarray(phi_L, dtype=float), np.asarray(theta_L, dtype=float)
    return np.stack([-np.sin(th) * np.cos(ph), np.sin(ph), -np.cos(th) * np.cos(ph)], axis=-1)


def cable_jacobian(phi_L: npt.ArrayLike, theta_L: npt.ArrayLike) -> FloatArray:
    """Eq. 3: J = dn/d(phi_L, theta_L), shape (..., 3, 2)."""
    ph, th = np.asarray(phi_L, dtype=float), np.asarray(theta_L, dtype=float)
    sp, cp, st, ct = np.sin(ph), np.cos(ph), np.sin(th), np.cos(th)
    col_phi = np.stack([st * sp, cp, ct * sp], axis=-1)
    col_theta = np.stack([-ct * cp, np.zeros_like(cp), st * cp], axis=-1)
    return np.stack([col_phi, col_theta], axis=-1)


def cable_angles(n: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Invert Eq. 2 for a unit vector n (normalised here): phi_L = asin(n_y), theta_L = atan2(-n_x, -n_z)."""
    v = np.asarray(n, dtype=float)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    phi = np.arcsin(np.clip(v[..., 1], -1.0, 1.0))
    theta = np.arctan2(-v[..., 0], -v[..., 2])
    return phi, theta


def cable_rates(n: npt.ArrayLike, n_dot: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Invert Eq. 3 by least squares: eta_dot = (J^T J)^-1 J^T n_dot, with J^T J = diag(1, cos^2 phi_L)."""
    phi, theta = cable_angles(n)
    J = cable_jacobian(phi, theta)
    nd = np.asarray(n_dot, dtype=float)
    phi_dot = np.einsum("...i,...i->...", J[..., :, 0], nd)
    # cos^2 phi_L vanishes only with the cable horizontal (phi_L = +-90 deg), far outside a flight envelope.
    theta_dot = np.einsum("...i,...i->...", J[..., :, 1], nd) / np.maximum(np.cos(phi) ** 2, 1e-9)
    return phi_dot, theta_dot


def cable_state(n: FloatArray, n_dot: FloatArray) -> tuple[float, float, float, float]:
    """(phi_L, theta_L, phi_L_dot, theta_L_dot) of one unit vector and its rate: cable_angles and
    cable_rates in scalar arithmetic, for the estimator's per-update path."""
    norm = math.sqrt(float(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]))
    nx, ny, nz = float(n[0]) / norm, float(n[1]) / norm, float(n[2]) / norm
    phi = math.asin(max(-1.0, min(1.0, ny)))
    theta = math.atan2(-nx, -nz)
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    dx, dy, dz = float(n_dot[0]), float(n_dot[1]), float(n_dot[2])
    phi_dot = st * sp * dx + cp * dy + ct * sp * dz
    theta_dot = (-ct * cp * dx + st * cp * dz) / max(cp * cp, 1e-9)
    return phi, theta, phi_dot, theta_dot
