"""The simulated vehicle's flight modes as controllers: from the mode and its targets to the attitude and
climb-rate command the plant flies. GUIDED's attitude targets (levelled after GUID_TIMEOUT), STABILIZE,
LAND, RTL's stages, and a cascaded position controller for GUIDED's position hold, LOITER and BRAKE."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from cableflight.control.fallback import tilt_for
from cableflight.mavlink.ardupilot import CopterMode

if TYPE_CHECKING:
    from cableflight.sim.vehicle import SimulatedCopter

__all__ = ["ModeControllers"]

FloatArray = npt.NDArray[np.float64]
GRAVITY = 9.80665


class ModeControllers:
    def __init__(self, copter: SimulatedCopter) -> None:
        self.copter = copter
        self._vz_integral = 0.0

    def reset(self) -> None:
        """On the ground: the vertical loop's integrator starts again from nothing."""
        self._vz_integral = 0.0

    def command(self, dt_s: float) -> FloatArray:
        """The attitude (roll, pitch, yaw rad, FLU in ENU) and climb-rate command of the current mode."""
        c = self.copter
        g = c.guided
        if c.flying_angle():
            if c.now_s - g.last_target_s > max(c.params["GUID_TIMEOUT"][0], 0.1):
                g.roll = g.pitch = g.climb_m_s = 0.0  # level at the current target yaw, no climb: drifts
                g.throttle = None
            return np.array([g.roll, g.pitch, g.yaw, g.climb_m_s])
        if c.mode == CopterMode.STABILIZE:
            return np.array([0.0, 0.0, c.yaw_target, 0.0])
        if c.mode == CopterMode.LAND:
            c.position_target[2] = -1.0
            return self._position_command(dt_s, descend_m_s=c.params["LAND_SPEED"][0] / 100.0)
        if c.mode == CopterMode.RTL:
            return self._rtl_command(dt_s)
        return self._position_command(dt_s)  # GUIDED position hold, LOITER, BRAKE

    def _rtl_command(self, dt_s: float) -> FloatArray:
        """Climb to RTL_ALT where it is, fly home at that height, then LAND (ArduCopter's RTL stages)."""
        c = self.copter
        pos = c.plant.state.position_m
        rtl_alt = max(c.params["RTL_ALT"][0] / 100.0, 2.0)
        if np.hypot(pos[0], pos[1]) <= 1.0 and np.linalg.norm(c.plant.state.velocity_m_s[:2]) < 0.5:
            c.enter(CopterMode.LAND)
            return self._position_command(dt_s, descend_m_s=c.params["LAND_SPEED"][0] / 100.0)
        cruise = max(rtl_alt, float(pos[2]))
        climbing = pos[2] < rtl_alt - 0.5
        c.position_target = np.array([pos[0], pos[1], cruise]) if climbing else np.array([0.0, 0.0, cruise])
        return self._position_command(dt_s)

    def _position_command(self, dt_s: float, descend_m_s: float | None = None) -> FloatArray:
        """A cascaded position controller (P on position, PD on velocity) to attitude and climb targets."""
        c = self.copter
        s, p = c.plant.state, c.params
        err = c.position_target - s.position_m
        speed_max = p["WPNAV_SPEED"][0] / 100.0
        v_target = np.clip(1.0 * err[:2], -speed_max, speed_max)
        accel = 2.0 * (v_target - s.velocity_m_s[:2])
        a_max = GRAVITY * math.tan(math.radians(p["ANGLE_MAX"][0] / 100.0))
        norm = float(np.linalg.norm(accel))
        if norm > a_max:
            accel *= a_max / norm
        yaw = c.yaw_target
        roll, pitch = tilt_for(accel, yaw)
        if descend_m_s is not None:
            climb = -descend_m_s
        else:
            climb = float(np.clip(1.0 * err[2], -p["WPNAV_SPEED_DN"][0] / 100.0, p["WPNAV_SPEED_UP"][0] / 100.0))
        # The vertical loop's integrator learns the load's pull (the thrust law knows only the vehicle).
        self._vz_integral += 1.5 * (climb - s.velocity_m_s[2]) * dt_s
        self._vz_integral = float(np.clip(self._vz_integral, -1.0, 1.0))
        return np.array([roll, pitch, yaw, climb + self._vz_integral])
