"""ArduCopter's MAVLink vocabulary the project uses: custom modes, the thrust-field mapping, parameters.

Facts from ArduCopter's source and SITL (see ../shared/facts/ardupilot-guided.md): in GUIDED the
SET_ATTITUDE_TARGET thrust field is a climb rate, 0.5 meaning none, scaled by WPNAV_SPEED_UP above and
WPNAV_SPEED_DN below (cm/s), unless GUID_OPTIONS bit 3 makes it raw thrust in [-1, 1].
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "ATTITUDE_TARGET_MASK",
    "GUID_OPTIONS_THRUST_AS_THRUST",
    "CopterMode",
    "climb_rate_from_thrust",
    "thrust_from_climb_rate",
]


class CopterMode(IntEnum):
    """ArduCopter's custom_mode numbers (the subset cable flights use)."""

    STABILIZE = 0
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17

    @classmethod
    def named(cls, name: str) -> CopterMode:
        try:
            return cls[name.upper()]
        except KeyError:
            raise ValueError(f"unknown ArduCopter mode {name!r} (known: {', '.join(m.name for m in cls)})") from None


# SET_ATTITUDE_TARGET type_mask bits ArduCopter honours.
IGNORE_BODY_ROLL_RATE, IGNORE_BODY_PITCH_RATE, IGNORE_BODY_YAW_RATE = 1, 2, 4
IGNORE_THROTTLE, IGNORE_ATTITUDE = 64, 128
# Body rates all ignored (ArduCopter takes all three or none; a mix resets GUIDED to a velocity hold).
ATTITUDE_TARGET_MASK = IGNORE_BODY_ROLL_RATE | IGNORE_BODY_PITCH_RATE | IGNORE_BODY_YAW_RATE
GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3


def thrust_from_climb_rate(climb_m_s: float, speed_up_cm_s: float, speed_dn_cm_s: float) -> float:
    """The thrust field for a climb rate in GUIDED (clamped to what the vehicle will fly): in [0, 1]. A speed
    of 0 (or less) in the climb's direction leaves the vehicle none: 0.5, hold the height (preflight refuses
    such a vehicle; this only keeps a parameter changed in flight from raising in the target path)."""
    if climb_m_s >= 0.0:
        return 0.5 + 0.5 * min(climb_m_s * 100.0 / speed_up_cm_s, 1.0) if speed_up_cm_s > 0 else 0.5
    return 0.5 - 0.5 * min(-climb_m_s * 100.0 / speed_dn_cm_s, 1.0) if speed_dn_cm_s > 0 else 0.5


def climb_rate_from_thrust(thrust: float, speed_up_cm_s: float, speed_dn_cm_s: float) -> float:
    """ArduCopter's reading of the thrust field (GCS_MAVLink_Copter.cpp): climb rate in m/s, up positive."""
    t = min(max(thrust, 0.0), 1.0)
    if t > 0.5:
        return (t - 0.5) * 2.0 * speed_up_cm_s / 100.0
    if t < 0.5:
        return -(0.5 - t) * 2.0 * speed_dn_cm_s / 100.0
    return 0.0
