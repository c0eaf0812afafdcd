"""A simulated ArduCopter: the autopilot's behaviour for what cableflight uses, over the plant's physics.

`SimulatedCopter` is driven only by `receive(msg)` (a MAVLink message from a client, answered with the
messages ArduCopter would send) and `step(dt_s)` (physics and the autopilot's loops); `due()` yields the
telemetry streams at their intervals. The TCP server around it is sim/sitl_server.py. Everything here is
in the project's frames (ENU/FLU); messages cross to NED/FRD through mavlink/ned.py only. This module
holds the vehicle's state, commands, modes, arming, parameters and GUIDED's attitude targets; beside it
are its telemetry (vehicle_streams.py), its mission protocol (vehicle_missions.py) and its flight modes'
controllers (vehicle_modes.py).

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
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mavlink.ardupilot import (
    GUID_OPTIONS_THRUST_AS_THRUST,
    IGNORE_ATTITUDE,
    IGNORE_THROTTLE,
    CopterMode,
    climb_rate_from_thrust,
)
from cableflight.mavlink.ned import (
    euler_enu_flu_from_ned_frd,
    rotation_from_quaternion,
)
from cableflight.sim.plant import Plant
from cableflight.sim.vehicle_missions import MissionStore
from cableflight.sim.vehicle_modes import ModeControllers
from cableflight.sim.vehicle_streams import TelemetryStreams

__all__ = ["DEFAULT_PARAMS", "SimulatedCopter", "VehicleFaults"]

FloatArray = npt.NDArray[np.float64]
Message = Any  # a pymavlink MAVLink_message

REAL32, INT8, INT16, INT32 = (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_INT16,
                              mav.MAV_PARAM_TYPE_INT32)
# ArduCopter 4.x defaults for what a cable flight touches (values, MAVLink types).
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "SYSID_THISMAV": (1, INT16), "SYSID_MYGCS": (255, INT16), "ARMING_CHECK": (1, INT32), "DISARM_DELAY": (10, INT8),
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
    line_noise_until_s: float = -math.inf  # until then (vehicle clock) its frames go out garbled, with noise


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
        self.mission_store = MissionStore()
        self.streams = TelemetryStreams(self)
        self.modes = ModeControllers(self)
        self.statustexts: list[tuple[int, str]] = []
        self.used_mAh = 0.0
        self._landed_since_s = 0.0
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

    @property
    def missions(self) -> dict[int, list[Message]]:
        return self.mission_store.missions

    @property
    def intervals(self) -> dict[str, float]:
        return self.streams.intervals

    def due(self) -> list[Message]:
        """The stream messages whose interval has come round at now_s."""
        return self.streams.due()

    def heartbeat(self) -> Message:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (CopterMode.GUIDED, CopterMode.RTL, CopterMode.LAND, CopterMode.LOITER, CopterMode.BRAKE):
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                             int(self.mode), status, 3)

    def landed_state(self) -> int:
        if self.landed:
            return int(mav.MAV_LANDED_STATE_ON_GROUND)
        if self.mode == CopterMode.LAND:
            return int(mav.MAV_LANDED_STATE_LANDING)
        return int(mav.MAV_LANDED_STATE_IN_AIR)

    def current_a(self) -> float:
        return (30.0 if not self.landed else 3.0) if self.armed else 0.8

    def battery(self) -> tuple[float, int]:
        fraction = max(0.0, 1.0 - self.used_mAh / self.params["BATT_CAPACITY"][0])
        return 19.2 + 6.0 * fraction, round(100 * fraction)

    # ---- what the vehicle is told -------------------------------------------------------------------

    def receive(self, msg: Message) -> list[Message]:
        """Handle one message from a client; returns ArduCopter's answers."""
        if self.faults.drop_probability and self.rng.random() < self.faults.drop_probability:
            return []
        self.received.append(msg)
        kind = msg.get_type().lower()
        handler = getattr(self, f"_on_{kind}", None) or self.mission_store.handler(kind)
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
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: lambda: self.streams.set_interval(int(p[0]), p[1]),
            mav.MAV_CMD_REQUEST_MESSAGE: lambda: self.streams.request(int(p[0])),
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda: (mav.MAV_RESULT_ACCEPTED, [self.version()]),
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

    def version(self) -> Message:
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
        self.enter(mode)
        return mav.MAV_RESULT_ACCEPTED, []

    def enter(self, mode: CopterMode) -> None:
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

    def _on_request_data_stream(self, msg: Message) -> list[Message]:
        return self.streams.on_request_data_stream(msg)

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
            command = self.modes.command(dt_s)
            self.plant.throttle = self.guided.throttle if self.flying_angle() else None
            self.plant.advance(command, dt_s)
            self._check_touchdown()
        else:
            self.plant.t_s += dt_s
        self._disarm_when_landed()
        self.used_mAh += self.current_a() * self.faults.battery_drain_factor * dt_s / 3.6
        self.now_s += dt_s

    def flying_angle(self) -> bool:
        return self.mode == CopterMode.GUIDED and self.guided.angle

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
        self.modes.reset()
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
