"""The fallback controller: a position hold from the vehicle state alone, for when the NMPC fails.

Cascaded P on position to a velocity target, P on velocity to an acceleration, tilted into roll and pitch
(FLU: pitch + tilts the thrust ahead, roll + to the right), a climb rate from the height error. Gentle on
purpose (a swinging load is pumped by sharp inputs): it only has to bridge a few control steps or hold
until the mission hands the vehicle to the autopilot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["FallbackGains", "hold_position", "tilt_for"]

FloatArray = npt.NDArray[np.float64]
GRAVITY = 9.80665


@dataclass(frozen=True, slots=True)
class FallbackGains:
    position_per_s: float = 0.8
    velocity_per_s: float = 1.5
    max_speed_m_s: float = 2.0
    max_tilt_rad: float = math.radians(15.0)
    climb_per_s: float = 0.8
    max_climb_m_s: float = 1.0


def hold_position(x: FloatArray, target_m: FloatArray, yaw_rad: float, gains: FallbackGains | None = None,
                  hover_climb_m_s: float = 0.0) -> FloatArray:
    """(roll, pitch, yaw, climb) towards `target_m` from the state x (position, velocity first)."""
    g = gains or FallbackGains()
    err = np.asarray(target_m, dtype=float) - x[:3]
    v_target = np.clip(g.position_per_s * err[:2], -g.max_speed_m_s, g.max_speed_m_s)
    accel = g.velocity_per_s * (v_target - x[3:5])
    a_max = GRAVITY * math.tan(g.max_tilt_rad)
    norm = float(np.linalg.norm(accel))
    if norm > a_max:
        accel = accel * (a_max / norm)
    roll, pitch = tilt_for(accel, yaw_rad)
    climb = float(np.clip(g.climb_per_s * err[2], -g.max_climb_m_s, g.max_climb_m_s)) + hover_climb_m_s
    return np.array([roll, pitch, yaw_rad, climb])


def tilt_for(accel_en: FloatArray, yaw_rad: float) -> tuple[float, float]:
    """Roll and pitch (FLU in ENU) that tilt the thrust to accelerate by accel_en (east, north) at yaw_rad:
    a positive pitch tilts it ahead, a positive roll to the right (-y, so "left" enters negated)."""
    forward = math.cos(yaw_rad) * accel_en[0] + math.sin(yaw_rad) * accel_en[1]
    left = -math.sin(yaw_rad) * accel_en[0] + math.cos(yaw_rad) * accel_en[1]
    return -math.atan2(left, GRAVITY), math.atan2(forward, GRAVITY)
