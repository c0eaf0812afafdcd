"""The pendulum a dry run against real SITL hangs from the vehicle: it hangs, swings at its period, and a
pivot accelerating at a swings it about atan(a / g) out to twice that."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from cableflight.sim.telemetry_pendulum import TelemetryPendulum

G = 9.80665


def _fly(p: TelemetryPendulum, velocity: Callable[[float], Any], seconds: float, rate_hz: float = 50.0) -> np.ndarray:
    out = []
    for k in range(round(seconds * rate_hz) + 1):
        t = k / rate_hz
        out.append(p.update(t, velocity(t)))
    return np.array(out)


def test_a_vehicle_at_rest_leaves_the_cable_hanging() -> None:
    states = _fly(TelemetryPendulum(1.7), lambda t: np.zeros(3), 5.0)
    np.testing.assert_allclose(states, 0.0, atol=1e-12)


def test_a_steady_acceleration_swings_the_cable_back_to_twice_atan_a_over_g() -> None:
    a = 1.0  # m/s^2 east, from rest: the classic pendulum in an accelerating frame
    p = TelemetryPendulum(1.7, damping_per_s=0.0, accel_time_constant_s=1e-3)
    states = _fly(p, lambda t: np.array([a * t, 0.0, 0.0]), 6.0, rate_hz=100.0)
    theta = states[:, 1]
    # Accelerating east tilts the load west: n_x < 0 is theta_L > 0 in Eq. 2.
    assert theta.max() > 0 and abs(states[:, 0]).max() < 1e-9
    np.testing.assert_allclose(theta.max(), 2 * math.atan(a / G), rtol=0.03)
    # ... at the period of a pendulum under sqrt(g^2 + a^2): the first return to hanging after one period.
    period = 2 * math.pi * math.sqrt(1.7 / math.hypot(G, a))
    t_back = (np.flatnonzero(theta[50:] < 1e-3)[0] + 50) / 100.0
    np.testing.assert_allclose(t_back, period, rtol=0.04)


def test_a_gap_in_the_telemetry_holds_the_swing_and_a_jump_is_not_an_impulse() -> None:
    p = TelemetryPendulum(1.7)
    p.update(0.0, [0.0, 0.0, 0.0])
    before = p.update(0.02, [0.0, 0.0, 0.0])
    after = p.update(5.0, [3.0, 0.0, 0.0])  # five seconds later and moving: not a 150 m/s^2 kick
    np.testing.assert_allclose(after, before)
    assert np.all(np.isfinite(p.update(5.02, [np.nan, 0.0, 0.0])))  # a bad sample is skipped
