"""Vehicle motion for simulated scenes: a smooth analytic path and the attitude a multirotor needs for it.

Position is a sum of sinusoids (the vehicle is already flying when the recording starts), so velocity and
acceleration are exact derivatives and the pendulum sees the true pivot acceleration. Roll and pitch tilt
the thrust axis along a + g e_z (as a multirotor must to accelerate), plus a small vibration; yaw drifts
slowly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from cableflight.frames import GRAVITY_M_S2, euler_zyx

__all__ = ["HoverAt", "VehicleMotion", "WanderingFlight"]

FloatArray = npt.NDArray[np.float64]


class VehicleMotion(Protocol):
    """Position, velocity, acceleration of the vehicle in W and its attitude (roll, pitch, yaw)."""

    def position(self, t_s: float) -> FloatArray:
        """Position of the origin of B in W."""
        ...

    def acceleration(self, t_s: float) -> FloatArray:
        """Acceleration of the origin of B in W."""
        ...

    def attitude(self, t_s: float) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of B in W."""
        ...


@dataclass(frozen=True, slots=True)
class HoverAt:
    """A fixed pivot and a level body: the paper's indoor rig, where W coincides with B."""

    x_W: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def position(self, t_s: float) -> FloatArray:
        return np.array(self.x_W)

    def acceleration(self, t_s: float) -> FloatArray:
        return np.zeros(3)

    def attitude(self, t_s: float) -> tuple[float, float, float]:
        return 0.0, 0.0, 0.0


@dataclass(frozen=True, slots=True)
class WanderingFlight:
    """Flight at a given height with sinusoidal manoeuvres, drawn from a seed."""

    height_m: float
    amplitude_m: FloatArray  # (k, 3) per harmonic and axis
    omega_rad_s: FloatArray  # (k,)
    phase_rad: FloatArray  # (k, 3)
    yaw_rate_rad_s: float
    vibration_rad: float
    vibration_hz: FloatArray  # (2,) roll and pitch

    @classmethod
    def random(cls, rng: np.random.Generator, height_m: float, speed_m_s: float,
               periods_s: tuple[float, float] = (8.0, 16.0)) -> WanderingFlight:
        """Manoeuvres of about speed_m_s with periods of 8-16 s, away from the pendulum's own (4 s for
        3.8 m), tilting less than about 10 deg as a transport flight does, so the load stays in view.
        Shorter periods at a higher speed are aggressive flight: 4-8 s at 1.5 m/s tilts 10-25 deg at
        body rates of 20-40 deg/s (95th percentile, vibration included)."""
        k = 3
        omega = rng.uniform(2 * np.pi / periods_s[1], 2 * np.pi / periods_s[0], size=k)
        amp = rng.normal(0.0, 1.0, size=(k, 3)) * (speed_m_s / omega[:, None]) / np.sqrt(k)
        amp[:, 2] *= 0.15  # multirotors hold height far better than they hold position
        return cls(
            height_m=height_m,
            amplitude_m=amp,
            omega_rad_s=omega,
            phase_rad=rng.uniform(0, 2 * np.pi, size=(k, 3)),
            yaw_rate_rad_s=float(rng.uniform(-0.15, 0.15)),
            vibration_rad=float(np.deg2rad(rng.uniform(0.2, 0.6))),
            vibration_hz=rng.uniform(2.0, 6.0, size=2),
        )

    def _wave(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        arg = self.omega_rad_s[:, None] * t + self.phase_rad
        w = self.omega_rad_s[:, None]
        x = (self.amplitude_m * (np.sin(arg) - np.sin(self.phase_rad))).sum(axis=0)
        v = (self.amplitude_m * w * np.cos(arg)).sum(axis=0)
        a = (-self.amplitude_m * w * w * np.sin(arg)).sum(axis=0)
        return x, v, a

    def position(self, t_s: float) -> FloatArray:
        x, _, _ = self._wave(t_s)
        out: FloatArray = x + np.array([0.0, 0.0, self.height_m])
        return out

    def acceleration(self, t_s: float) -> FloatArray:
        _, _, a = self._wave(t_s)
        return a

    def attitude(self, t_s: float) -> tuple[float, float, float]:
        yaw = self.yaw_rate_rad_s * t_s
        thrust = self.acceleration(t_s) + np.array([0.0, 0.0, GRAVITY_M_S2])
        z_B = thrust / np.linalg.norm(thrust)
        x_c = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        y_B = np.cross(z_B, x_c)
        y_B /= np.linalg.norm(y_B)
        x_B = np.cross(y_B, z_B)
        roll, pitch, yaw_out = euler_zyx(np.column_stack([x_B, y_B, z_B]))
        jitter = self.vibration_rad * np.sin(2 * np.pi * self.vibration_hz * t_s)
        return float(roll + jitter[0]), float(pitch + jitter[1]), float(yaw_out)
