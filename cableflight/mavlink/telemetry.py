"""The autopilot's telemetry as the project's types: converted once from NED/FRD to ENU/FLU on arrival."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mavlink.ned import euler_enu_flu_from_ned_frd, ned_to_enu

__all__ = ["STREAMS_HZ", "CableTruth", "Telemetry", "TelemetryFeed", "TelemetryListener"]

FloatArray = npt.NDArray[np.float64]
Message = Any
# What the NMPC and the mission need, and how often (SET_MESSAGE_INTERVAL on connect).
STREAMS_HZ = {
    mav.MAVLINK_MSG_ID_ATTITUDE: 50.0, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0, mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0, mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
}
EKF_POSITION_OK = mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS | mav.EKF_VELOCITY_HORIZ


@dataclass(frozen=True, slots=True)
class CableTruth:
    """The true cable state a simulated vehicle publishes (NAMED_VALUE_FLOAT CBL_*), W frame."""

    t_boot_s: float
    phi_L: float
    theta_L: float
    phi_L_dot: float
    theta_L_dot: float


# Fields that must be numbers within these bounds for the message to be taken: angles within a turn, rates
# under 100 rad/s, a position within 1,000 km of the EKF's origin, a speed under 1 km/s.
_BOUNDS = {"ATTITUDE": {"roll": 7.0, "pitch": 7.0, "yaw": 7.0, "rollspeed": 100.0, "pitchspeed": 100.0,
                        "yawspeed": 100.0},
           "LOCAL_POSITION_NED": {"x": 1e6, "y": 1e6, "z": 1e6, "vx": 1e3, "vy": 1e3, "vz": 1e3},
           "NAMED_VALUE_FLOAT": {"value": math.inf}}
_CABLE_TRUTH_NAMES = frozenset({"CBL_PHI", "CBL_THT", "CBL_PHID", "CBL_THTD"})


@dataclass
class Telemetry:
    """Latest values; each group with the monotonic time it arrived (nan before the first)."""

    position_m: FloatArray = field(default_factory=lambda: np.full(3, np.nan))  # ENU from the EKF origin
    velocity_m_s: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    attitude_rad: FloatArray = field(default_factory=lambda: np.full(3, np.nan))  # roll, pitch, yaw: FLU in ENU
    rates_rad_s: FloatArray = field(default_factory=lambda: np.full(3, np.nan))  # FLU body rates
    global_position: tuple[float, float, float] | None = None  # lat, lon deg, alt m AMSL
    relative_alt_m: float = math.nan
    home: tuple[float, float, float] | None = None
    mode: CopterMode | int | None = None
    armed: bool = False
    landed_state: int = mav.MAV_LANDED_STATE_UNDEFINED
    battery_voltage_v: float = math.nan
    battery_remaining_pct: int = -1
    ekf_flags: int = 0
    status_texts: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=50))
    cable_truth: CableTruth | None = None
    autopilot_boot_s: float = math.nan
    received_s: dict[str, float] = field(default_factory=dict)
    # Every NAMED_VALUE_FLOAT by name: (value, monotonic arrival), e.g. a load cell's tension.
    named_values: dict[str, tuple[float, float]] = field(default_factory=dict)
    _cable_parts: dict[str, float] = field(default_factory=dict)
    rejected: int = 0  # the autopilot's messages not taken (a NaN where a number must be)

    @property
    def ekf_position_ok(self) -> bool:
        return bool(self.ekf_flags & EKF_POSITION_OK == EKF_POSITION_OK)

    @property
    def in_air(self) -> bool:
        return self.landed_state in (mav.MAV_LANDED_STATE_IN_AIR, mav.MAV_LANDED_STATE_TAKEOFF,
                                     mav.MAV_LANDED_STATE_LANDING)

    def age_s(self, kind: str, now_s: float | None = None) -> float:
        """Seconds since `kind` (a message type) last arrived; inf if never."""
        t = self.received_s.get(kind)
        return math.inf if t is None else (time.monotonic() if now_s is None else now_s) - t

    def update(self, msg: Message, autopilot: tuple[int, int], now_s: float | None = None) -> bool:
        """Fold one message from the autopilot (system, component) into the latest values; False when it is
        not taken (another system's, a type not kept, a NaN or absurd value where a number must be)."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) != autopilot:
            return False
        kind = msg.get_type()
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is None:
            return False
        values = ((getattr(msg, name), limit) for name, limit in _BOUNDS.get(kind, {}).items())
        if not all(math.isfinite(value) and abs(value) <= limit for value, limit in values):
            self.rejected += 1  # a NaN or absurd pose or cable value is no measurement: the last good one stands
            return False
        handler(msg)
        self.received_s[kind] = time.monotonic() if now_s is None else now_s
        return True

    def _on_attitude(self, m: Message) -> None:
        self.attitude_rad = np.array(euler_enu_flu_from_ned_frd(m.roll, m.pitch, m.yaw))
        self.rates_rad_s = np.array([m.rollspeed, -m.pitchspeed, -m.yawspeed])  # FRD -> FLU
        self.autopilot_boot_s = m.time_boot_ms / 1000.0

    def _on_local_position_ned(self, m: Message) -> None:
        self.position_m = ned_to_enu([m.x, m.y, m.z])
        self.velocity_m_s = ned_to_enu([m.vx, m.vy, m.vz])

    def _on_global_position_int(self, m: Message) -> None:
        self.global_position = (m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0)
        self.relative_alt_m = m.relative_alt / 1000.0

    def _on_home_position(self, m: Message) -> None:
        self.home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)

    def _on_heartbeat(self, m: Message) -> None:
        try:
            self.mode = CopterMode(m.custom_mode)
        except ValueError:
            self.mode = int(m.custom_mode)
        self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def _on_extended_sys_state(self, m: Message) -> None:
        self.landed_state = int(m.landed_state)

    def _on_sys_status(self, m: Message) -> None:
        self.battery_voltage_v = m.voltage_battery / 1000.0
        self.battery_remaining_pct = int(m.battery_remaining)

    def _on_battery_status(self, m: Message) -> None:
        self.battery_remaining_pct = int(m.battery_remaining)

    def _on_ekf_status_report(self, m: Message) -> None:
        self.ekf_flags = int(m.flags)

    def _on_statustext(self, m: Message) -> None:
        text = m.text.decode(errors="replace") if isinstance(m.text, bytes) else m.text
        self.status_texts.append((time.monotonic(), int(m.severity), text.rstrip("\x00")))

    def _on_named_value_float(self, m: Message) -> None:
        name = m.name.decode(errors="replace") if isinstance(m.name, bytes) else m.name
        name = name.rstrip("\x00")
        self.named_values[name] = (float(m.value), time.monotonic())
        if name not in _CABLE_TRUTH_NAMES:
            return
        self._cable_parts[name] = float(m.value)
        if name == "CBL_THTD" and len(self._cable_parts) == 4:  # the last of the four in each burst
            p = self._cable_parts
            self.cable_truth = CableTruth(m.time_boot_ms / 1000.0, p["CBL_PHI"], p["CBL_THT"], p["CBL_PHID"],
                                          p["CBL_THTD"])


TelemetryListener = Callable[[Message, Telemetry], None]


class TelemetryFeed(Protocol):
    """Where a part of the daemon (the estimator's attitude feed, the simulated camera) hears the autopilot:
    `listener(msg, telemetry)` runs in the link's reader after `msg` has updated `telemetry`."""

    def subscribe(self, listener: TelemetryListener) -> None: ...
