"""Commands to the autopilot that need an answer: COMMAND_ACK, PARAM_VALUE or TIMESYNC, with retries.

Every call registers the answer it waits for before sending, retries on silence (a lost frame), and
raises CommandError with ArduPilot's verdict (DENIED, FAILED, UNSUPPORTED...) or the timeout, by name.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.errors import CableflightError
from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mavlink.link import MavLink
from cableflight.mavlink.telemetry import Telemetry

__all__ = ["ClockOffset", "CommandError", "Commander"]

Message = Any
ACK_TIMEOUT_S = 1.5  # ArduPilot acks within a loop or two; a missing ack after this is a lost frame
RETRIES = 3
RESULT_NAMES = {v.name: k for k, v in mav.enums["MAV_RESULT"].items()}
_RESULT_BY_VALUE = {k: v.name.removeprefix("MAV_RESULT_") for k, v in mav.enums["MAV_RESULT"].items()}
_COMMAND_NAMES = {k: v.name.removeprefix("MAV_CMD_") for k, v in mav.enums["MAV_CMD"].items()}


class CommandError(CableflightError):
    """The autopilot refused or did not answer a command (the message names both)."""


@dataclass(frozen=True, slots=True)
class ClockOffset:
    """autopilot_time_ns ~= local_monotonic_ns + offset_ns, measured to within the round trip."""

    offset_ns: int
    round_trip_ns: int


class Commander:
    """Mode changes, arming, takeoff, landing, parameters, stream rates and clock sync over one link."""

    def __init__(self, link: MavLink, telemetry: Telemetry | None = None, timeout_s: float = ACK_TIMEOUT_S,
                 retries: int = RETRIES) -> None:
        self.link, self.telemetry, self.timeout_s, self.retries = link, telemetry, timeout_s, retries

    async def command(self, command: int, *params: float) -> None:
        """Send COMMAND_LONG until acked; CommandError unless ACCEPTED (IN_PROGRESS waits on)."""
        name = _COMMAND_NAMES.get(command, str(command))
        for attempt in range(self.retries):
            waiter = self.link.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
            self.link.command_long(command, *params, confirmation=attempt)
            ack = await waiter.wait(self.timeout_s)
            while ack is not None and ack.result == mav.MAV_RESULT_IN_PROGRESS:
                waiter = self.link.expect(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
                ack = await waiter.wait(self.timeout_s * 4)
            if ack is None:
                continue
            if ack.result != mav.MAV_RESULT_ACCEPTED:
                raise CommandError(f"{name}: autopilot answered {_RESULT_BY_VALUE.get(ack.result, ack.result)}"
                                   f"{self._last_text()}")
            return
        raise CommandError(f"{name}: no COMMAND_ACK after {self.retries} tries of {self.timeout_s:g} s")

    def _last_text(self) -> str:
        """The autopilot's reason, when it said one just now ("PreArm: Need Position Estimate")."""
        if self.telemetry is None or not self.telemetry.status_texts:
            return ""
        when, _severity, text = self.telemetry.status_texts[-1]
        return f" ({text})" if time.monotonic() - when < 2.0 else ""

    async def set_mode(self, mode: CopterMode | str) -> None:
        m = CopterMode.named(mode) if isinstance(mode, str) else mode
        await self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(m))

    async def arm(self) -> None:
        await self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    async def disarm(self, force: bool = False) -> None:
        await self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)

    async def takeoff(self, altitude_m: float) -> None:
        await self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, altitude_m)

    async def land(self) -> None:
        await self.set_mode(CopterMode.LAND)

    async def set_message_interval(self, message_id: int, rate_hz: float) -> None:
        """rate_hz > 0 streams at that rate; 0 stops it."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
        await self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_us)

    async def get_param(self, name: str, tries: int | None = None) -> float:
        """The parameter's value; CommandError after `tries` (default: the retries) requests unanswered."""
        tries = tries or self.retries
        for _ in range(tries):
            waiter = self.link.expect(lambda m: m.get_type() == "PARAM_VALUE" and _param_id(m) == name)
            self.link.send(mav.MAVLink_param_request_read_message(self.link.target_system, self.link.target_component,
                                                                  name.encode(), -1))
            answer = await waiter.wait(self.timeout_s)
            if answer is not None:
                return float(answer.param_value)
        raise CommandError(f"parameter {name}: no PARAM_VALUE after {tries} tries (not on this vehicle?)")

    async def set_param(self, name: str, value: float, param_type: int = mav.MAV_PARAM_TYPE_REAL32) -> None:
        """Set and confirm by the echoed PARAM_VALUE (an integer parameter rounds: compared within 1e-3)."""
        for _ in range(self.retries):
            waiter = self.link.expect(lambda m: m.get_type() == "PARAM_VALUE" and _param_id(m) == name)
            self.link.send(mav.MAVLink_param_set_message(self.link.target_system, self.link.target_component,
                                                         name.encode(), float(value), param_type))
            answer = await waiter.wait(self.timeout_s)
            if answer is None:
                continue
            if abs(float(answer.param_value) - float(value)) > 1e-3 * max(1.0, abs(float(value))):
                raise CommandError(f"parameter {name}: set {value}, autopilot kept {answer.param_value}")
            return
        raise CommandError(f"parameter {name}: no PARAM_VALUE after {self.retries} tries (not on this vehicle?)")

    async def timesync(self, samples: int = 5) -> ClockOffset:
        """The autopilot's clock against ours by TIMESYNC round trips; the tightest round trip wins."""
        best: ClockOffset | None = None
        for _ in range(samples):
            sent = time.monotonic_ns()
            waiter = self.link.expect(_timesync_answer(sent))
            self.link.send(mav.MAVLink_timesync_message(0, sent))
            answer = await waiter.wait(self.timeout_s)
            if answer is None:
                continue
            back = time.monotonic_ns()
            offset = ClockOffset(int(answer.tc1 - statistics.mean((sent, back))), back - sent)
            if best is None or offset.round_trip_ns < best.round_trip_ns:
                best = offset
        if best is None:
            raise CommandError(f"TIMESYNC: no answer to {samples} requests")
        return best


def _param_id(msg: Message) -> str:
    raw = msg.param_id
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]


def _timesync_answer(sent_ns: int) -> Callable[[Message], bool]:
    return lambda m: bool(m.get_type() == "TIMESYNC" and m.tc1 != 0 and m.ts1 == sent_ns)
