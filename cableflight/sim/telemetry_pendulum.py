"""A simulated cable for a vehicle that has none: a spherical pendulum hung from the vehicle, driven by the
acceleration its telemetry shows, for a dry run against real ArduPilot SITL.

SITL flies no load, so nothing publishes a cable state; the daemon's simulated camera still needs one to
render. The pivot's acceleration comes from the EKF velocity (LOCAL_POSITION_NED, differenced and low-passed:
the velocity is already smooth, its difference at 10-50 Hz is not). The load is a point mass on a rigid rod:

    n'' = (I - n n^T)(g - a_P) / L - |n'|^2 n - c n'

with g = (0, 0, -9.81) in W (z up), a_P the pivot acceleration, L the cable length and c a small damping
for the air the real load would meet; and the air's push on it: a random acceleration (low-passed white
noise, seeded), for a real load never hangs still, and a cable that does not move gives an event camera
nothing (the estimator, fed a perfectly still cable, reported angles 15-25 deg off). The coupling is one
way: the swing does not push the vehicle back, as a real load would; against the project's own simulated
vehicle the plant's coupled cable is used instead.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from cableflight.frames import cable_state
from cableflight.sim.pendulum import PendulumState, step_pendulum

__all__ = ["TelemetryPendulum"]

FloatArray = npt.NDArray[np.float64]

MAX_STEP_S = 0.002  # RK4 substep: a 1.7 m cable's period is 2.6 s, its swing well resolved
AIR_CORRELATION_S = 1.0
MAX_GAP_S = 0.5  # a longer silence in the telemetry: hold the swing rather than integrate a guess across it


class TelemetryPendulum:
    def __init__(self, length_m: float, damping_per_s: float = 0.05, accel_time_constant_s: float = 0.05,
                 air_m_s2: float = 0.0, seed: int = 0) -> None:
        self.length_m, self.damping_per_s, self.tau_s = length_m, damping_per_s, accel_time_constant_s
        self.air_m_s2, self._rng, self._air = air_m_s2, np.random.default_rng(seed), np.zeros(3)
        self.n = np.array([0.0, 0.0, -1.0])  # hanging
        self.n_dot = np.zeros(3)
        self.accel_W = np.zeros(3)
        self._last: tuple[float, FloatArray] | None = None

    def update(self, t_s: float, velocity_W: npt.ArrayLike) -> tuple[float, float, float, float]:
        """Advance to t_s with the pivot velocity seen then; returns (phi_L, theta_L, phi_L_dot, theta_L_dot)."""
        v = np.asarray(velocity_W, dtype=float)
        if self._last is not None and np.all(np.isfinite(v)):
            t0, v0 = self._last
            dt = t_s - t0
            if 0.0 < dt <= MAX_GAP_S:
                raw = (v - v0) / dt
                alpha = 1.0 - math.exp(-dt / self.tau_s)
                self.accel_W = self.accel_W + alpha * (raw - self.accel_W)
                if self.air_m_s2 > 0:  # gusts on the load: a first-order process with a 1 s correlation
                    keep = math.exp(-dt / AIR_CORRELATION_S)
                    self._air = keep * self._air + math.sqrt(1 - keep**2) * self.air_m_s2 * self._rng.normal(size=3)
                self._integrate(dt)
            elif dt > MAX_GAP_S:
                self.accel_W = np.zeros(3)
        if np.all(np.isfinite(v)):
            self._last = (t_s, v)
        return cable_state(self.n, self.n_dot)

    def _integrate(self, dt: float) -> None:
        steps = max(1, math.ceil(dt / MAX_STEP_S))
        h = dt / steps
        # The air pushes the load as the pivot's acceleration would pull it the other way.
        pivot = self.accel_W - self._air
        state = PendulumState(self.n, self.n_dot)
        for _ in range(steps):
            state = step_pendulum(state, h, self.length_m, lambda _t: pivot, 0.0, self.damping_per_s)
        self.n, self.n_dot = state.n, state.n_dot
