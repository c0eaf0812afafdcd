"""A simulated ArduCopter: the autopilot's behaviour for what cableflight uses, over the plant's physics.

`SimulatedCopter` is driven only by `receive(msg)` (a MAVLink message from a client, answered with the
messages ArduCopter would send) and `step(dt_s)` (physics and the autopilot's loops); `due()` yields the
telemetry streams at their intervals. The TCP server around it is sim/sitl_server.py. Everything here is
in the project's frames (ENU/FLU); messages cross to NED/FRD through mavlink/ned.py only.

Behaviour, as ArduCopter (see ../shared/facts/ardupilot-guided.md): modes STABILIZE, GUIDED, LOITER,
BRAKE, RTL, LAND (by SET_MODE and MAV_CMD_DO_SET_MODE); arming by MAV_CMD_COMPONENT_ARM_DISARM, refused
without a position estimate or outside GUIDED/LOITER, disarming refused in the air unless forced;
MAV_CMD_NAV_TAKEOFF in GUIDED; SET_ATTITUDE_TARGET honoured only in GUIDED with ArduCopter's mask rules
and thrust mapping, levelled after GUID_TIMEOUT without one; the mission protocol for missions and
fences; parameters; SET_MESSAGE_INTERVAL and REQUEST_MESSAGE; TIMESYNC; COMMAND_ACK for every command.
Not modelled: the load's contact with the ground (landed, the vehicle and the hanging cable are frozen),
RC input, AUTO missions, terrain.

The true cable state goes out as NAMED_VALUE_FLOAT "CBL_PHI", "CBL_THT" (rad) and "CBL_PHID", "CBL_THTD"
(rad/s): the paper's phi_L, theta_L in W (ENU) and their rates, for the simulated camera; and "CBL_TENS", the
cable's tension in N, as a load cell under the vehicle would publish it (e.g. from a Lua script).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.control.fallback import tilt_for
from cableflight.frames import cable_state
from cableflight.mavlink.ardupilot import (
    GUID_OPTIONS_THRUST_AS_THRUST,
    IGNORE_ATTITUDE,
    IGNORE_THROTTLE,
    CopterMode,
    climb_rate_from_thrust,
)
from cableflight.mavlink.ned import (
    enu_to_ned,
    euler_enu_flu_from_ned_frd,
    euler_ned_frd_from_enu_flu,
    rotation_from_quaternion,
)
from cableflight.mission.geodesy import geodetic_from_enu
from cableflight.sim.plant import Plant

__all__ = ["DEFAULT_PARAMS", "SimulatedCopter", "VehicleFaults"]

FloatArray = npt.NDArray[np.float64]
Message = Any  # a pymavlink MAVLink_message

REAL32, INT8, INT16, INT32 = (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_INT16,
                              mav.MAV_PARAM_TYPE_INT32)
# ArduCopter 4.x defaults for what a cable flight touches (values, MAVLink types).
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "SYSID_THISMAV": (1, INT16), "ARMING_CHECK": (1, INT32), "DISARM_DELAY": (10, INT8),
    "GUID_TIMEOUT": (3.0, REAL32), "GUID_OPTIONS": (0, INT32),
    "WPNAV_SPEED": (500.0, REAL32), "WPNAV_SPEED_UP": (250.0, REAL32), "WPNAV_SPEED_DN": (150.0, REAL32),
    "WPNAV_ACCEL": (250.0, REAL32), "WPNAV_RADIUS": (200.0, REAL32), "ANGLE_MAX": (3000, INT16),
    "LAND_SPEED": (50, INT16), "RTL_ALT": (1500, INT32), "RTL_SPEED": (0, INT16),
    "FS_THR_ENABLE": (1, INT8), "FS_GCS_ENABLE": (0, INT8), "FS_GCS_TIMEOUT": (5.0, REAL32),
    "FS_EKF_ACTION": (1, INT8), "FS_OPTIONS": (16, INT32),
    "BATT_CAPACITY": (16000, INT32), "BATT_LOW_VOLT": (21.0, REAL32), "BATT_CRT_VOLT": (19.8, REAL32),
    "BATT_FS_LOW_ACT": (2, INT8), "BATT_FS_CRT_ACT": (1, INT8),
    "FENCE_ENABLE": (0, INT8), "FENCE_TYPE": (7, INT8), "FENCE_ACTION": (1, INT8),
    "FENCE_ALT_MAX": (100.0, REAL32), "FENCE_RADIUS": (300.0, REAL32), "FENCE_MARGIN": (2.0, REAL32),
    "MOT_THST_HOVER": (0.35, REAL32), "PSC_VELZ_P": (5.0, REAL32), "ATC_INPUT_TC": (0.15, REAL32),
}
ARMABLE_MODES = frozenset({CopterMode.GUIDED, CopterMode.LOITER})
FLYABLE_MODES = frozenset({CopterMode.STABILIZE, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE,
                           CopterMode.RTL, CopterMode.LAND})
FORCE_DISARM_MAGIC = 21196  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that disarms in the air
# Default stream intervals (s) before any SET_MESSAGE_INTERVAL, like SITL's SR0 defaults at a few Hz. The
# cable's NAMED_VALUE_FLOATs only when asked, as from an ArduPilot script: streamed unasked at 100 Hz they
# were 670 messages a second that a daemon replaying a recording parsed for nothing (8 % of its loop).
DEFAULT_INTERVALS_S = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "ATTITUDE": 0.25, "GLOBAL_POSITION_INT": 0.25,
    "LOCAL_POSITION_NED": 0.25, "EXTENDED_SYS_STATE": 1.0, "BATTERY_STATUS": 1.0, "EKF_STATUS_REPORT": 1.0,
    "HOME_POSITION": 5.0, "SYSTEM_TIME": 1.0, "CABLE_STATE": 0.0,
}
_STREAM_IDS = {"HEARTBEAT": mav.MAVLINK_MSG_ID_HEARTBEAT, "SYS_STATUS": mav.MAVLINK_MSG_ID_SYS_STATUS,
               "ATTITUDE": mav.MAVLINK_MSG_ID_ATTITUDE, "GLOBAL_POSITION_INT": mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
               "LOCAL_POSITION_NED": mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
               "EXTENDED_SYS_STATE": mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
               "BATTERY_STATUS": mav.MAVLINK_MSG_ID_BATTERY_STATUS,
               "EKF_STATUS_REPORT": mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
               "HOME_POSITION": mav.MAVLINK_MSG_ID_HOME_POSITION, "SYSTEM_TIME": mav.MAVLINK_MSG_ID_SYSTEM_TIME,
               "CABLE_STATE": mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT}
_STREAM_BY_ID = {v: k for k, v in _STREAM_IDS.items()}
GRAVITY = 9.80665


@dataclass
class VehicleFaults:
    """Knobs for tests: what the simulated vehicle gets wrong on purpose."""

    drop_probability: float = 0.0  # each message in either direction
    delay_s: float = 0.0  # added to every outgoing message
    corrupt_probability: float = 0.0  # outgoing frames with a flipped byte
    param_reads_ignored: int = 0  # the next this many PARAM_REQUEST_READs go unanswered
    heartbeat_stopped: bool = False
    rejected_modes: frozenset[CopterMode] = frozenset()
    position_lost: bool = False  # the EKF loses its position estimate
    battery_drain_factor: float = 1.0


@dataclass
class _Guided:
    """GUIDED's submode: a position hold (after takeoff, or after a reset) or an attitude target."""

    angle: bool = False
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    climb_m_s: float = 0.0
    throttle: float | None = None
    last_target_s: float = -math.inf


@dataclass
class _Upload:
    mission_type: int
    count: int
    items: list[Message] = field(default_factory=list)


class SimulatedCopter:
    """ArduCopter's behaviour for cableflight's messages, over `plant` (positions ENU from home)."""

    def __init__(self, plant: Plant, home: tuple[float, float, float], seed: int = 0,
                 position_ready_after_s: float = 1.0, faults: VehicleFaults | None = None) -> None:
        self.plant, self.home = plant, home
        self.faults = faults or VehicleFaults()
        self.rng = np.random.default_rng(seed)
        self.now_s = 0.0
        self.mode = CopterMode.STABILIZE
        self.armed = False
        self.landed = True
        self.params = {name: [float(v), t] for name, (v, t) in DEFAULT_PARAMS.items()}
        self.position_ready_after_s = position_ready_after_s
        self.guided = _Guided()
        self.position_target = plant.state.position_m.copy()
        self.yaw_target = float(plant.state.attitude_rad[2])
        self.missions: dict[int, list[Message]] = {mav.MAV_MISSION_TYPE_MISSION: [], mav.MAV_MISSION_TYPE_FENCE: [],
                                                   mav.MAV_MISSION_TYPE_RALLY: []}
        self.mission_current = 0
        self._upload: _Upload | None = None
        self.intervals = {name: s for name, s in DEFAULT_INTERVALS_S.items()}
        self._next_due = dict.fromkeys(self.intervals, 0.0)
        self.statustexts: list[tuple[int, str]] = []
        self.used_mAh = 0.0
        self._landed_since_s = 0.0
        self._vz_integral = 0.0
        self.received: list[Message] = []  # a record for tests: every message that got through

    # ---- what the vehicle reports -------------------------------------------------------------------

    @property
    def param(self) -> dict[str, float]:
        return {name: value for name, (value, _) in self.params.items()}

    @property
    def position_ok(self) -> bool:
        return self.now_s >= self.position_ready_after_s and not self.faults.position_lost

    def _text(self, severity: int, text: str) -> Message:
        self.statustexts.append((severity, text))
        return mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)

    def _heartbeat(self) -> Message:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (CopterMode.GUIDED, CopterMode.RTL, CopterMode.LAND, CopterMode.LOITER, CopterMode.BRAKE):
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                             int(self.mode), status, 3)

    def _boot_ms(self) -> int:
        return int(self.now_s * 1000) & 0xFFFFFFFF

    def _stream(self, name: str) -> Message | list[Message] | None:
        """The current value of a stream (None when the vehicle has nothing to say, e.g. no position yet)."""
        return getattr(self, f"_msg_{name.lower()}")()

    def _msg_heartbeat(self) -> Message | None:
        return None if self.faults.heartbeat_stopped else self._heartbeat()

    def _msg_attitude(self) -> Message:
        roll, pitch, yaw = euler_ned_frd_from_enu_flu(*self.plant.state.attitude_rad)
        return mav.MAVLink_attitude_message(self._boot_ms(), roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _msg_local_position_ned(self) -> Message | None:
        if not self.position_ok:
            return None
        s = self.plant.state
        return mav.MAVLink_local_position_ned_message(self._boot_ms(), *enu_to_ned(s.position_m),
                                                      *enu_to_ned(s.velocity_m_s))

    def _msg_global_position_int(self) -> Message | None:
        return self._global_position() if self.position_ok else None

    def _msg_home_position(self) -> Message:
        return self._home_position()

    def _msg_extended_sys_state(self) -> Message:
        return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_MC, self._landed_state())

    def _msg_sys_status(self) -> Message:
        volts, remaining = self._battery()
        sensors = 0x3FFFFF
        return mav.MAVLink_sys_status_message(sensors, sensors, sensors, 200, int(volts * 1000),
                                              int(self._current_a() * 100), remaining, 0, 0, 0, 0, 0, 0)

    def _msg_battery_status(self) -> Message:
        volts, remaining = self._battery()
        cells = [int(volts * 1000 / 6)] * 6 + [65535] * 4
        return mav.MAVLink_battery_status_message(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500,
                                                  cells, int(self._current_a() * 100), int(self.used_mAh), -1,
                                                  remaining)

    def _msg_ekf_status_report(self) -> Message:
        flags = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT
        if self.position_ok:
            flags |= (mav.EKF_POS_HORIZ_REL | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS
                      | mav.EKF_PRED_POS_HORIZ_REL | mav.EKF_PRED_POS_HORIZ_ABS)
        return mav.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.1, 0.0)

    def _msg_system_time(self) -> Message:
        return mav.MAVLink_system_time_message(0, self._boot_ms())

    def _msg_cable_state(self) -> list[Message]:
        s = self.plant.state
        phi, theta, phi_dot, theta_dot = cable_state(s.n, s.n_dot)
        t = self._boot_ms()
        return [mav.MAVLink_named_value_float_message(t, key.encode(), value) for key, value in
                (("CBL_PHI", phi), ("CBL_THT", theta), ("CBL_PHID", phi_dot), ("CBL_THTD", theta_dot),
                 ("CBL_TENS", self.plant.tension_N))]

    def _global_position(self) -> Message:
        s = self.plant.state
        lat, lon, alt = geodetic_from_enu(s.position_m, self.home)
        v = enu_to_ned(s.velocity_m_s)
        heading = math.degrees(math.pi / 2 - s.attitude_rad[2]) % 360.0
        return mav.MAVLink_global_position_int_message(
            self._boot_ms(), round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(s.position_m[2] * 1000),
            round(v[0] * 100), round(v[1] * 100), round(v[2] * 100), round(heading * 100) % 36000)

    def _home_position(self) -> Message:
        lat, lon, alt = self.home
        return mav.MAVLink_home_position_message(round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                                 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _landed_state(self) -> int:
        if self.landed:
            return int(mav.MAV_LANDED_STATE_ON_GROUND)
        if self.mode == CopterMode.LAND:
            return int(mav.MAV_LANDED_STATE_LANDING)
        return int(mav.MAV_LANDED_STATE_IN_AIR)

    def _current_a(self) -> float:
        return (30.0 if not self.landed else 3.0) if self.armed else 0.8

    def _battery(self) -> tuple[float, int]:
        fraction = max(0.0, 1.0 - self.used_mAh / self.params["BATT_CAPACITY"][0])
        return 19.2 + 6.0 * fraction, round(100 * fraction)

    def due(self) -> list[Message]:
        """The stream messages whose interval has come round at now_s."""
        out: list[Message] = []
        for name, interval in self.intervals.items():
            if interval <= 0 or self.now_s + 1e-9 < self._next_due[name]:
                continue
            self._next_due[name] = max(self._next_due[name] + interval, self.now_s)
            msg = self._stream(name)
            if isinstance(msg, list):
                out.extend(msg)
            elif msg is not None:
                out.append(msg)
        return out

    # ---- what the vehicle is told -------------------------------------------------------------------

    def receive(self, msg: Message) -> list[Message]:
        """Handle one message from a client; returns ArduCopter's answers."""
        if self.faults.drop_probability and self.rng.random() < self.faults.drop_probability:
            return []
        self.received.append(msg)
        handler = getattr(self, f"_on_{msg.get_type().lower()}", None)
        return handler(msg) if handler is not None else []

    def _on_command_long(self, msg: Message) -> list[Message]:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        return self._command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent())

    def _on_command_int(self, msg: Message) -> list[Message]:
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
        return self._command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent())

    def _ack(self, command: int, result: int, sysid: int, compid: int) -> Message:
        return mav.MAVLink_command_ack_message(command, result, 0, 0, sysid, compid)

    def _command(self, command: int, p: list[float], sysid: int, compid: int) -> list[Message]:
        handlers: dict[int, Callable[[], tuple[int, list[Message]]]] = {
            mav.MAV_CMD_DO_SET_MODE: lambda: self._set_mode(int(p[1])),
            mav.MAV_CMD_COMPONENT_ARM_DISARM: lambda: self._arm(p[0] > 0.5, int(p[1]) == FORCE_DISARM_MAGIC),
            mav.MAV_CMD_NAV_TAKEOFF: lambda: self._takeoff(p[6]),
            mav.MAV_CMD_NAV_LAND: lambda: self._set_mode(int(CopterMode.LAND)),
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda: self._set_mode(int(CopterMode.RTL)),
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: lambda: self._set_interval(int(p[0]), p[1]),
            mav.MAV_CMD_REQUEST_MESSAGE: lambda: self._request_message(int(p[0])),
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda: (mav.MAV_RESULT_ACCEPTED, [self._version()]),
        }
        handler = handlers.get(command)
        if handler is None:
            return [self._ack(command, mav.MAV_RESULT_UNSUPPORTED, sysid, compid)]
        result, extra = handler()
        # Status texts first: ArduPilot says why (a PreArm failure) while handling, before it acks; messages
        # asked for (REQUEST_MESSAGE) follow the ack.
        texts = [m for m in extra if m.get_type() == "STATUSTEXT"]
        rest = [m for m in extra if m.get_type() != "STATUSTEXT"]
        return [*texts, self._ack(command, result, sysid, compid), *rest]

    def _version(self) -> Message:
        caps = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        return mav.MAVLink_autopilot_version_message(caps, 0x04060000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                     0x1209, 0x5740, 1, [0] * 18)

    def _on_set_mode(self, msg: Message) -> list[Message]:
        result, extra = self._set_mode(int(msg.custom_mode))
        return [self._ack(mav.MAVLINK_MSG_ID_SET_MODE, result, msg.get_srcSystem(), msg.get_srcComponent()), *extra]

    def _set_mode(self, number: int) -> tuple[int, list[Message]]:
        try:
            mode = CopterMode(number)
        except ValueError:
            return mav.MAV_RESULT_DENIED, [self._text(mav.MAV_SEVERITY_WARNING, f"Unknown mode {number}")]
        needs_position = mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE, CopterMode.RTL)
        if mode not in FLYABLE_MODES or mode in self.faults.rejected_modes or (needs_position and not self.position_ok):
            refused = self._text(mav.MAV_SEVERITY_WARNING, f"Flight mode change failed {mode.name}")
            return mav.MAV_RESULT_FAILED, [refused]
        self._enter(mode)
        return mav.MAV_RESULT_ACCEPTED, []

    def _enter(self, mode: CopterMode) -> None:
        self.mode = mode
        self.guided = _Guided()
        self.plant.throttle = None
        self.position_target = self.plant.state.position_m.copy()
        self.yaw_target = float(self.plant.state.attitude_rad[2])

    def _arm(self, arm: bool, force: bool) -> tuple[int, list[Message]]:
        if not arm:
            if self.armed and not self.landed and not force:
                return mav.MAV_RESULT_FAILED, [self._text(mav.MAV_SEVERITY_CRITICAL, "Disarm: vehicle is flying")]
            self.armed = False
            return mav.MAV_RESULT_ACCEPTED, []
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED, []
        if not self.position_ok:
            return mav.MAV_RESULT_FAILED, [self._text(mav.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")]
        if self.mode not in ARMABLE_MODES:
            return mav.MAV_RESULT_FAILED, [self._text(mav.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")]
        self.armed = True
        self._landed_since_s = self.now_s
        return mav.MAV_RESULT_ACCEPTED, [self._text(mav.MAV_SEVERITY_INFO, "Arming motors")]

    def _takeoff(self, altitude_m: float) -> tuple[int, list[Message]]:
        if self.mode != CopterMode.GUIDED or not self.armed or not self.landed:
            return mav.MAV_RESULT_FAILED, []
        self.landed = False
        self.guided = _Guided()
        self.position_target = self.plant.state.position_m.copy()
        self.position_target[2] = max(altitude_m, 1.0)
        return mav.MAV_RESULT_ACCEPTED, [self._text(mav.MAV_SEVERITY_INFO, f"Takeoff to {altitude_m:.1f} m")]

    def _set_interval(self, msg_id: int, interval_us: float) -> tuple[int, list[Message]]:
        name = _STREAM_BY_ID.get(msg_id)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED, []
        if interval_us < 0:
            self.intervals[name] = 0.0
        elif interval_us == 0:
            self.intervals[name] = DEFAULT_INTERVALS_S[name]
        else:
            self.intervals[name] = interval_us / 1e6
        self._next_due[name] = self.now_s
        return mav.MAV_RESULT_ACCEPTED, []

    def _request_message(self, msg_id: int) -> tuple[int, list[Message]]:
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mav.MAV_RESULT_ACCEPTED, [self._version()]
        name = _STREAM_BY_ID.get(msg_id)
        msg = self._stream(name) if name is not None else None
        if msg is None:
            return mav.MAV_RESULT_UNSUPPORTED if name is None else mav.MAV_RESULT_TEMPORARILY_REJECTED, []
        return mav.MAV_RESULT_ACCEPTED, msg if isinstance(msg, list) else [msg]

    def _on_request_data_stream(self, msg: Message) -> list[Message]:
        # MAVProxy's and older GCSs' way: a rate for everything.
        if msg.req_message_rate > 0 and msg.start_stop:
            for name in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
                self.intervals[name] = 1.0 / msg.req_message_rate
        return []

    def _on_timesync(self, msg: Message) -> list[Message]:
        if msg.tc1 != 0:
            return []
        return [mav.MAVLink_timesync_message(int(self.now_s * 1e9), msg.ts1)]

    def _on_heartbeat(self, msg: Message) -> list[Message]:
        return []

    # ---- parameters ---------------------------------------------------------------------------------

    def _param_value(self, name: str) -> Message:
        names = list(self.params)
        value, ptype = self.params[name]
        return mav.MAVLink_param_value_message(name.encode(), float(value), ptype, len(names), names.index(name))

    def _on_param_request_list(self, msg: Message) -> list[Message]:
        return [self._param_value(name) for name in self.params]

    def _on_param_request_read(self, msg: Message) -> list[Message]:
        if self.faults.param_reads_ignored > 0:
            self.faults.param_reads_ignored -= 1
            return []
        names = list(self.params)
        if msg.param_index >= 0:
            return [self._param_value(names[msg.param_index])] if msg.param_index < len(names) else []
        name = _param_name(msg.param_id)
        return [self._param_value(name)] if name in self.params else []

    def _on_param_set(self, msg: Message) -> list[Message]:
        name = _param_name(msg.param_id)
        if name not in self.params:
            return []  # ArduPilot says nothing about a parameter it does not have
        ptype = self.params[name][1]
        self.params[name][0] = float(msg.param_value) if ptype == REAL32 else float(round(msg.param_value))
        return [self._param_value(name)]

    # ---- missions -----------------------------------------------------------------------------------

    def _on_mission_count(self, msg: Message) -> list[Message]:
        self._upload = _Upload(int(msg.mission_type), int(msg.count))
        if msg.count == 0:
            self.missions[int(msg.mission_type)] = []
            self._upload = None
            return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]
        return [self._mission_request(msg, 0)]

    def _mission_request(self, msg: Message, seq: int) -> Message:
        return mav.MAVLink_mission_request_int_message(msg.get_srcSystem(), msg.get_srcComponent(), seq,
                                                       self._upload.mission_type if self._upload else 0)

    def _mission_ack(self, msg: Message, result: int, mission_type: int | None = None) -> Message:
        kind = int(msg.mission_type) if mission_type is None else mission_type
        return mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, kind)

    def _on_mission_item_int(self, msg: Message) -> list[Message]:
        up = self._upload
        stored = self.missions.get(int(msg.mission_type), [])
        if up is None and stored and msg.seq == len(stored) - 1:
            return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]  # our final ACK was lost: say it again
        if up is None or int(msg.mission_type) != up.mission_type:
            return [self._mission_ack(msg, mav.MAV_MISSION_ERROR)]
        if msg.seq != len(up.items):
            if msg.seq < len(up.items):  # a repeat: the request went missing; ask again for the next
                return [self._mission_request(msg, len(up.items))]
            return [self._mission_ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)]
        if up.mission_type == mav.MAV_MISSION_TYPE_MISSION and msg.frame not in (0, 2, 3, 5, 6, 10, 11):
            self._upload = None
            return [self._mission_ack(msg, mav.MAV_MISSION_UNSUPPORTED_FRAME)]
        up.items.append(msg)
        if len(up.items) < up.count:
            return [self._mission_request(msg, len(up.items))]
        self.missions[up.mission_type] = up.items
        self._upload = None
        return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]

    def _on_mission_item(self, msg: Message) -> list[Message]:
        # The float variant is deprecated; ArduPilot still answers it, asking for the INT form.
        return [self._mission_ack(msg, mav.MAV_MISSION_UNSUPPORTED)]

    def _on_mission_request_list(self, msg: Message) -> list[Message]:
        items = self.missions.get(int(msg.mission_type), [])
        return [mav.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), len(items),
                                                  int(msg.mission_type))]

    def _on_mission_request_int(self, msg: Message) -> list[Message]:
        items = self.missions.get(int(msg.mission_type), [])
        if not 0 <= msg.seq < len(items):
            return [self._mission_ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)]
        it = items[msg.seq]
        current = int(it.seq == self.mission_current)
        return [mav.MAVLink_mission_item_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, int(msg.mission_type))]

    _on_mission_request = _on_mission_request_int

    def _on_mission_ack(self, msg: Message) -> list[Message]:
        return []

    def _on_mission_clear_all(self, msg: Message) -> list[Message]:
        self.missions[int(msg.mission_type)] = []
        return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]

    def _on_mission_set_current(self, msg: Message) -> list[Message]:
        if not 0 <= msg.seq < max(len(self.missions[mav.MAV_MISSION_TYPE_MISSION]), 1):
            return [self._mission_ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE, mav.MAV_MISSION_TYPE_MISSION)]
        self.mission_current = int(msg.seq)
        return [mav.MAVLink_mission_current_message(self.mission_current)]

    # ---- GUIDED attitude targets ----------------------------------------------------------------------

    def _on_set_attitude_target(self, msg: Message) -> list[Message]:
        if self.mode != CopterMode.GUIDED:
            return []  # ArduCopter ignores it outside GUIDED (and says nothing)
        mask = int(msg.type_mask)
        rates_ignored = mask & 0b111
        q = np.asarray(msg.q, dtype=float)
        if mask & IGNORE_THROTTLE or rates_ignored not in (0, 0b111) or (
                not mask & IGNORE_ATTITUDE and abs(float(np.linalg.norm(q)) - 1.0) > 1e-3):
            self._guided_velocity_hold()  # mode_guided.init(true): a zero velocity target
            return []
        g = self.guided
        if mask & IGNORE_ATTITUDE:
            if rates_ignored:  # neither attitude nor rates: nothing to fly
                self._guided_velocity_hold()
                return []
            g.roll, g.pitch, g.yaw = (g.roll, g.pitch, g.yaw) if g.angle else tuple(self.plant.state.attitude_rad)
        else:
            g.roll, g.pitch, g.yaw = euler_enu_flu_from_ned_frd(*_euler_of_quaternion(q))
        options = int(self.params["GUID_OPTIONS"][0])
        if options & GUID_OPTIONS_THRUST_AS_THRUST:
            g.throttle, g.climb_m_s = float(np.clip(msg.thrust, -1.0, 1.0)), 0.0
        else:
            g.throttle = None
            g.climb_m_s = climb_rate_from_thrust(msg.thrust, self.params["WPNAV_SPEED_UP"][0],
                                                 self.params["WPNAV_SPEED_DN"][0])
        g.angle, g.last_target_s = True, self.now_s
        if self.landed and self.armed and g.climb_m_s > 0.0:
            self.landed = False  # a positive climb while landed takes off (mode_guided.cpp)
        return []

    def _guided_velocity_hold(self) -> None:
        self.guided = _Guided()
        self.plant.throttle = None
        self.position_target = self.plant.state.position_m + 0.5 * self.plant.state.velocity_m_s

    # ---- the autopilot's loops and the physics --------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """dt_s of flight: the mode's controller, the plant, landing and battery."""
        if self.armed and not self.landed:
            command = self._mode_command(dt_s)
            self.plant.throttle = self.guided.throttle if self._flying_angle() else None
            self.plant.advance(command, dt_s)
            self._check_touchdown()
        else:
            self.plant.t_s += dt_s
        self._disarm_when_landed()
        self.used_mAh += self._current_a() * self.faults.battery_drain_factor * dt_s / 3.6
        self.now_s += dt_s

    def _flying_angle(self) -> bool:
        return self.mode == CopterMode.GUIDED and self.guided.angle

    def _mode_command(self, dt_s: float) -> FloatArray:
        g = self.guided
        if self._flying_angle():
            if self.now_s - g.last_target_s > max(self.params["GUID_TIMEOUT"][0], 0.1):
                g.roll = g.pitch = g.climb_m_s = 0.0  # level at the current target yaw, no climb: drifts
                g.throttle = None
            return np.array([g.roll, g.pitch, g.yaw, g.climb_m_s])
        if self.mode == CopterMode.STABILIZE:
            return np.array([0.0, 0.0, self.yaw_target, 0.0])
        if self.mode == CopterMode.LAND:
            self.position_target[2] = -1.0
            return self._position_command(dt_s, descend_m_s=self.params["LAND_SPEED"][0] / 100.0)
        if self.mode == CopterMode.RTL:
            return self._rtl_command(dt_s)
        return self._position_command(dt_s)  # GUIDED position hold, LOITER, BRAKE

    def _rtl_command(self, dt_s: float) -> FloatArray:
        """Climb to RTL_ALT where it is, fly home at that height, then LAND (ArduCopter's RTL stages)."""
        pos = self.plant.state.position_m
        rtl_alt = max(self.params["RTL_ALT"][0] / 100.0, 2.0)
        if np.hypot(pos[0], pos[1]) <= 1.0 and np.linalg.norm(self.plant.state.velocity_m_s[:2]) < 0.5:
            self._enter(CopterMode.LAND)
            return self._position_command(dt_s, descend_m_s=self.params["LAND_SPEED"][0] / 100.0)
        cruise = max(rtl_alt, float(pos[2]))
        climbing = pos[2] < rtl_alt - 0.5
        self.position_target = np.array([pos[0], pos[1], cruise]) if climbing else np.array([0.0, 0.0, cruise])
        return self._position_command(dt_s)

    def _position_command(self, dt_s: float, descend_m_s: float | None = None) -> FloatArray:
        """A cascaded position controller (P on position, PD on velocity) to attitude and climb targets."""
        s, p = self.plant.state, self.params
        err = self.position_target - s.position_m
        speed_max = p["WPNAV_SPEED"][0] / 100.0
        v_target = np.clip(1.0 * err[:2], -speed_max, speed_max)
        accel = 2.0 * (v_target - s.velocity_m_s[:2])
        a_max = GRAVITY * math.tan(math.radians(p["ANGLE_MAX"][0] / 100.0))
        norm = float(np.linalg.norm(accel))
        if norm > a_max:
            accel *= a_max / norm
        yaw = self.yaw_target
        roll, pitch = tilt_for(accel, yaw)
        if descend_m_s is not None:
            climb = -descend_m_s
        else:
            climb = float(np.clip(1.0 * err[2], -p["WPNAV_SPEED_DN"][0] / 100.0, p["WPNAV_SPEED_UP"][0] / 100.0))
        # The vertical loop's integrator learns the load's pull (the thrust law knows only the vehicle).
        self._vz_integral += 1.5 * (climb - s.velocity_m_s[2]) * dt_s
        self._vz_integral = float(np.clip(self._vz_integral, -1.0, 1.0))
        return np.array([roll, pitch, yaw, climb + self._vz_integral])

    def _check_touchdown(self) -> None:
        s = self.plant.state
        if s.position_m[2] > 0.0 or s.velocity_m_s[2] > -0.05:  # at the ground but not coming down: taking off
            return
        # On the ground: level, still; the hanging load is not simulated against the ground (module doc).
        self.plant.state = replace(s, position_m=np.array([s.position_m[0], s.position_m[1], 0.0]),
                                   velocity_m_s=np.zeros(3), attitude_rad=np.array([0.0, 0.0, s.attitude_rad[2]]),
                                   n=np.array([0.0, 0.0, -1.0]), n_dot=np.zeros(3))
        self.landed = True
        self._landed_since_s = self.now_s
        self._vz_integral = 0.0
        self.plant.throttle = None
        if self.mode == CopterMode.LAND:
            self.armed = False  # ArduCopter disarms on touchdown in LAND

    def _disarm_when_landed(self) -> None:
        if self.armed and self.landed and self.now_s - self._landed_since_s > self.params["DISARM_DELAY"][0] > 0:
            self.armed = False


def _param_name(raw: bytes | str) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]


def _euler_of_quaternion(q: FloatArray) -> tuple[float, float, float]:
    from cableflight.frames import euler_zyx

    r, p, y = euler_zyx(rotation_from_quaternion(q))
    return float(r), float(p), float(y)
