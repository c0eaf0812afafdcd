"""SET_ATTITUDE_TARGET from the controller's (roll, pitch, yaw, climb rate), as ArduCopter's GUIDED takes it.

The attitude goes out as a unit quaternion of FRD in NED, body rates ignored (all three: ArduCopter takes
all or none), the climb rate as the thrust field scaled by the vehicle's WPNAV_SPEED_UP / WPNAV_SPEED_DN
(read from it), or as raw thrust when GUID_OPTIONS bit 3 is set. Sends are rate-limited (default 100 Hz)
by a token bucket: a target arriving sooner replaces the pending one and goes out when a token is there, so
the newest target always wins and none waits longer than one interval. The bucket holds BURST_TOKENS, not
one: a strict minimum spacing phase-locks to a producer at the same rate (a solve 1 ms quicker than the
last makes its target wait 1 ms, and every later one waits as long: the daemon measured 9 ms); a quarter
token of slack absorbs that jitter and the average rate stays max_rate_hz. Latency (submit to written to
the transport) and the jitter of the send intervals are measured.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mavlink.ardupilot import ATTITUDE_TARGET_MASK, thrust_from_climb_rate
from cableflight.mavlink.link import MavLink
from cableflight.mavlink.ned import quaternion_ned_frd_from_enu_flu

__all__ = ["AttitudeTarget", "AttitudeTargetSender", "ThrustMapping"]

MAX_TILT_RAD = math.radians(45.0)  # never ask beyond this, whatever the controller says


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """What the controller wants, in the project's frames: FLU attitude in ENU, climb rate up positive."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    climb_m_s: float
    # When the newest event behind this target reached the host (monotonic s): for end-to-end latency.
    source_event_s: float = math.nan


@dataclass(frozen=True, slots=True)
class ThrustMapping:
    """The thrust field as ArduCopter reads it with GUID_OPTIONS bit 3 clear: a climb rate scaled by
    WPNAV_SPEED_UP/DN (cm/s). With the bit set it would be raw thrust, which the NMPC does not compute:
    preflight refuses such a vehicle (mission/preflight.py) rather than send it a climb rate as thrust."""

    speed_up_cm_s: float = 250.0
    speed_dn_cm_s: float = 150.0

    def thrust(self, climb_m_s: float) -> float:
        return thrust_from_climb_rate(climb_m_s, self.speed_up_cm_s, self.speed_dn_cm_s)


BURST_TOKENS = 1.25  # a target up to a quarter interval early goes at once; see the module docstring


class AttitudeTargetSender:
    """Rate-limited SET_ATTITUDE_TARGET over a link; `submit` never blocks, `run` is the sending task."""

    def __init__(self, link: MavLink, mapping: ThrustMapping, max_rate_hz: float = 100.0) -> None:
        self.link, self.mapping = link, mapping
        self.min_interval_s = 1.0 / max_rate_hz
        self._tokens, self._tokens_at = BURST_TOKENS, time.monotonic()
        self._pending: tuple[AttitudeTarget, float] | None = None
        self._wake = asyncio.Event()
        self._last_sent_s = -math.inf
        self.latencies_s: deque[float] = deque(maxlen=10_000)
        self.intervals_s: deque[float] = deque(maxlen=10_000)
        self.sent = 0
        self.end_to_end_s: deque[float] = deque(maxlen=10_000)  # newest event's arrival -> on the wire
        self.on_sent: Callable[[AttitudeTarget, float], None] | None = None  # (target, sent monotonic s)

    def message(self, target: AttitudeTarget, time_boot_ms: int = 0) -> object:
        """The MAVLink message for a target (the one place the target crosses to NED/FRD)."""
        roll = float(np.clip(target.roll_rad, -MAX_TILT_RAD, MAX_TILT_RAD))
        pitch = float(np.clip(target.pitch_rad, -MAX_TILT_RAD, MAX_TILT_RAD))
        q = quaternion_ned_frd_from_enu_flu(roll, pitch, target.yaw_rad)
        return mav.MAVLink_set_attitude_target_message(
            time_boot_ms, self.link.target_system, self.link.target_component, ATTITUDE_TARGET_MASK,
            [float(v) for v in q], 0.0, 0.0, 0.0, self.mapping.thrust(target.climb_m_s))

    def submit(self, target: AttitudeTarget) -> None:
        """Send this target as soon as the rate allows (replacing any not yet sent): at once when a token is
        there (a hop through the sending task cost 3 ms at the median on a busy loop), else by `run`."""
        now = time.monotonic()
        if self._pending is None and self._refill() >= 1.0:
            self._send(target, now)
            return
        self._pending = (target, now)
        self._wake.set()

    def wait_s(self) -> float:
        """How long until a target submitted now could go out (0: at once)."""
        return max(0.0, (1.0 - self._refill()) * self.min_interval_s)

    def _refill(self) -> float:
        now = time.monotonic()
        self._tokens = min(BURST_TOKENS, self._tokens + (now - self._tokens_at) / self.min_interval_s)
        self._tokens_at = now
        return self._tokens

    def clear(self) -> None:
        """Forget a pending target (streaming stops: nothing old goes out later)."""
        self._pending = None

    async def run(self) -> None:
        while True:
            await self._wake.wait()
            self._wake.clear()
            wait = (1.0 - self._refill()) * self.min_interval_s
            if wait > 0:
                await asyncio.sleep(wait)
                self._refill()
            if self._pending is None:
                continue
            target, submitted = self._pending
            self._pending = None
            self._send(target, submitted)

    def _send(self, target: AttitudeTarget, submitted: float) -> None:
        self._tokens -= 1.0
        queued = time.monotonic()
        if math.isfinite(self._last_sent_s):
            self.intervals_s.append(queued - self._last_sent_s)
        self._last_sent_s = queued
        self.sent += 1
        self.link.send(self.message(target), lambda written: self._written(target, submitted, written))

    def _written(self, target: AttitudeTarget, submitted: float, written: float) -> None:
        self.latencies_s.append(written - submitted)
        if math.isfinite(target.source_event_s):
            self.end_to_end_s.append(written - target.source_event_s)
        if self.on_sent is not None:
            self.on_sent(target, written)
