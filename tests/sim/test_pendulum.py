from __future__ import annotations

import numpy as np
import pytest

from cableflight.frames import GRAVITY_M_S2, cable_vector
from cableflight.sim.pendulum import PendulumState, step_pendulum


def _still(t: float) -> np.ndarray:
    return np.zeros(3)


def test_small_swing_has_the_pendulum_period_and_keeps_its_energy() -> None:
    length, dt = 1.7, 5e-4
    state = PendulumState(cable_vector(np.deg2rad(3.0), 0.0), np.zeros(3))
    crossings, t, prev = [], 0.0, state.n[1]
    energy0 = GRAVITY_M_S2 * length * state.n[2]  # per unit mass; the load is at height l n_z
    for _ in range(int(6.0 / dt)):
        state = step_pendulum(state, dt, length, _still, t)
        t += dt
        if prev > 0 >= state.n[1]:
            crossings.append(t)
        prev = state.n[1]
    period = float(np.mean(np.diff(crossings)))
    assert period == pytest.approx(2 * np.pi * np.sqrt(length / GRAVITY_M_S2), rel=2e-3)
    energy = 0.5 * length**2 * state.n_dot @ state.n_dot + GRAVITY_M_S2 * length * state.n[2]
    assert energy == pytest.approx(energy0, rel=1e-6)
    assert np.linalg.norm(state.n) == pytest.approx(1.0)


def test_an_accelerating_pivot_swings_the_load_backwards() -> None:
    state = PendulumState(np.array([0.0, 0.0, -1.0]), np.zeros(3))
    for k in range(200):
        state = step_pendulum(state, 1e-3, 2.0, lambda t: np.array([2.0, 0.0, 0.0]), k * 1e-3)
    assert state.n[0] < -0.01  # the load lags behind a pivot accelerating towards +x
