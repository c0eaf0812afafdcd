"""A true nonlinear spherical pendulum on a moving pivot, integrated in Cartesian form.

The state is the unit vector n (pivot -> load) and its rate. With the pivot accelerating by a_p,
l n'' = (I - n n^T)(g - a_p) - l |n'|^2 n - c n', which keeps every term Eq. 4 drops. RK4 steps, then
n is renormalised and n' projected onto the tangent plane so the constraint does not drift.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.frames import GRAVITY_M_S2

__all__ = ["PendulumState", "step_pendulum"]

FloatArray = npt.NDArray[np.float64]
_G_W: FloatArray = np.array([0.0, 0.0, -GRAVITY_M_S2], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class PendulumState:
    """Cable unit vector in W (pivot to load) and its time derivative."""

    n: FloatArray
    n_dot: FloatArray


def _accel(n: FloatArray, n_dot: FloatArray, a_pivot: FloatArray, length_m: float, damping: float) -> FloatArray:
    rel = _G_W - a_pivot
    tangential = rel - n * float(n @ rel)
    return tangential / length_m - float(n_dot @ n_dot) * n - damping * n_dot


def step_pendulum(
    state: PendulumState,
    dt_s: float,
    length_m: float,
    pivot_accel: Callable[[float], FloatArray],
    t_s: float,
    damping_per_s: float = 0.0,
) -> PendulumState:
    """One RK4 step of length dt_s from time t_s; pivot_accel(t) gives the pivot's acceleration in W."""
    def f(n: FloatArray, nd: FloatArray, t: float) -> tuple[FloatArray, FloatArray]:
        return nd, _accel(n, nd, pivot_accel(t), length_m, damping_per_s)

    n0, v0 = state.n, state.n_dot
    k1n, k1v = f(n0, v0, t_s)
    k2n, k2v = f(n0 + 0.5 * dt_s * k1n, v0 + 0.5 * dt_s * k1v, t_s + 0.5 * dt_s)
    k3n, k3v = f(n0 + 0.5 * dt_s * k2n, v0 + 0.5 * dt_s * k2v, t_s + 0.5 * dt_s)
    k4n, k4v = f(n0 + dt_s * k3n, v0 + dt_s * k3v, t_s + dt_s)
    n1 = n0 + dt_s / 6.0 * (k1n + 2 * k2n + 2 * k3n + k4n)
    v1 = v0 + dt_s / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    n1 = n1 / np.linalg.norm(n1)
    v1 = v1 - n1 * float(n1 @ v1)
    return PendulumState(n1, v1)
