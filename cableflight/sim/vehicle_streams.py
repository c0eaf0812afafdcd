"""The simulated vehicle's telemetry: each stream's message built from the copter's state, sent when its
interval comes round, the intervals set as ArduCopter sets them (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
REQUEST_DATA_STREAM). Positions cross to NED through mavlink/ned.py only."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.frames import cable_state
from cableflight.mavlink.ned import enu_to_ned, euler_ned_frd_from_enu_flu
from cableflight.mission.geodesy import geodetic_from_enu

if TYPE_CHECKING:
    from cableflight.sim.vehicle import SimulatedCopter

__all__ = ["DEFAULT_INTERVALS_S", "TelemetryStreams"]

Message = Any  # a pymavlink MAVLink_message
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


class TelemetryStreams:
    def __init__(self, copter: SimulatedCopter) -> None:
        self.copter = copter
        self.intervals = dict(DEFAULT_INTERVALS_S)
        self._next_due = dict.fromkeys(self.intervals, 0.0)

    def boot_ms(self) -> int:
        return int(self.copter.now_s * 1000) & 0xFFFFFFFF

    def message(self, name: str) -> Message | list[Message] | None:
        """The current value of a stream (None when the vehicle has nothing to say, e.g. no position yet)."""
        return getattr(self, f"_msg_{name.lower()}")()

    def _msg_heartbeat(self) -> Message | None:
        return None if self.copter.faults.heartbeat_stopped else self.copter.heartbeat()

    def _msg_attitude(self) -> Message:
        roll, pitch, yaw = euler_ned_frd_from_enu_flu(*self.copter.plant.state.attitude_rad)
        return mav.MAVLink_attitude_message(self.boot_ms(), roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _msg_local_position_ned(self) -> Message | None:
        if not self.copter.position_ok:
            return None
        s = self.copter.plant.state
        return mav.MAVLink_local_position_ned_message(self.boot_ms(), *enu_to_ned(s.position_m),
                                                      *enu_to_ned(s.velocity_m_s))

    def _msg_global_position_int(self) -> Message | None:
        return self.global_position() if self.copter.position_ok else None

    def _msg_home_position(self) -> Message:
        return self.home_position()

    def _msg_extended_sys_state(self) -> Message:
        return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_MC, self.copter.landed_state())

    def _msg_sys_status(self) -> Message:
        volts, remaining = self.copter.battery()
        sensors = 0x3FFFFF
        return mav.MAVLink_sys_status_message(sensors, sensors, sensors, 200, int(volts * 1000),
                                              int(self.copter.current_a() * 100), remaining, 0, 0, 0, 0, 0, 0)

    def _msg_battery_status(self) -> Message:
        c = self.copter
        volts, remaining = c.battery()
        cells = [int(volts * 1000 / 6)] * 6 + [65535] * 4
        return mav.MAVLink_battery_status_message(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500,
                                                  cells, int(c.current_a() * 100), int(c.used_mAh), -1, remaining)

    def _msg_ekf_status_report(self) -> Message:
        flags = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT
        if self.copter.position_ok:
            flags |= (mav.EKF_POS_HORIZ_REL | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS
                      | mav.EKF_PRED_POS_HORIZ_REL | mav.EKF_PRED_POS_HORIZ_ABS)
        return mav.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.1, 0.0)

    def _msg_system_time(self) -> Message:
        return mav.MAVLink_system_time_message(0, self.boot_ms())

    def _msg_cable_state(self) -> list[Message]:
        s = self.copter.plant.state
        phi, theta, phi_dot, theta_dot = cable_state(s.n, s.n_dot)
        t = self.boot_ms()
        return [mav.MAVLink_named_value_float_message(t, key.encode(), value) for key, value in
                (("CBL_PHI", phi), ("CBL_THT", theta), ("CBL_PHID", phi_dot), ("CBL_THTD", theta_dot),
                 ("CBL_TENS", self.copter.plant.tension_N))]

    def global_position(self) -> Message:
        s = self.copter.plant.state
        lat, lon, alt = geodetic_from_enu(s.position_m, self.copter.home)
        v = enu_to_ned(s.velocity_m_s)
        heading = math.degrees(math.pi / 2 - s.attitude_rad[2]) % 360.0
        return mav.MAVLink_global_position_int_message(
            self.boot_ms(), round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(s.position_m[2] * 1000),
            round(v[0] * 100), round(v[1] * 100), round(v[2] * 100), round(heading * 100) % 36000)

    def home_position(self) -> Message:
        lat, lon, alt = self.copter.home
        return mav.MAVLink_home_position_message(round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                                 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def due(self) -> list[Message]:
        """The stream messages whose interval has come round at now_s."""
        out: list[Message] = []
        for name, interval in self.intervals.items():
            if interval <= 0 or self.copter.now_s + 1e-9 < self._next_due[name]:
                continue
            self._next_due[name] = max(self._next_due[name] + interval, self.copter.now_s)
            msg = self.message(name)
            if isinstance(msg, list):
                out.extend(msg)
            elif msg is not None:
                out.append(msg)
        return out

    def set_interval(self, msg_id: int, interval_us: float) -> tuple[int, list[Message]]:
        name = _STREAM_BY_ID.get(msg_id)
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED, []
        if interval_us < 0:
            self.intervals[name] = 0.0
        elif interval_us == 0:
            self.intervals[name] = DEFAULT_INTERVALS_S[name]
        else:
            self.intervals[name] = interval_us / 1e6
        self._next_due[name] = self.copter.now_s
        return mav.MAV_RESULT_ACCEPTED, []

    def request(self, msg_id: int) -> tuple[int, list[Message]]:
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mav.MAV_RESULT_ACCEPTED, [self.copter.version()]
        name = _STREAM_BY_ID.get(msg_id)
        msg = self.message(name) if name is not None else None
        if msg is None:
            return mav.MAV_RESULT_UNSUPPORTED if name is None else mav.MAV_RESULT_TEMPORARILY_REJECTED, []
        return mav.MAV_RESULT_ACCEPTED, msg if isinstance(msg, list) else [msg]

    def on_request_data_stream(self, msg: Message) -> list[Message]:
        # MAVProxy's and older GCSs' way: a rate for everything.
        if msg.req_message_rate > 0 and msg.start_stop:
            for name in ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"):
                self.intervals[name] = 1.0 / msg.req_message_rate
        return []
