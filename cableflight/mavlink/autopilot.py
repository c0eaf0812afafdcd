"""The autopilot as the rest of cableflight sees it: one link, its telemetry, commands and target stream.

`Autopilot.run()` runs the link, the target sender and the set-up that follows each (re)connection:
request the telemetry streams, read WPNAV_SPEED_UP/DN for the thrust field's climb-rate scale, and sync
the clocks (GUID_OPTIONS, which decides how the thrust field is read, is preflight's to audit). The rest
of the daemon reads `telemetry`, calls `commander`, and `stream` / `stop_streaming`.
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.config import MavlinkConfig
from cableflight.errors import ConfigError
from cableflight.logs import get_logger
from cableflight.mavlink.attitude_target import AttitudeTarget, AttitudeTargetSender, ThrustMapping
from cableflight.mavlink.commands import ClockOffset, Commander, CommandError
from cableflight.mavlink.link import MavLink
from cableflight.mavlink.telemetry import STREAMS_HZ, Telemetry, TelemetryListener

__all__ = ["Autopilot"]

log = get_logger("cableflight.autopilot")
CABLE_TRUTH_HZ = 100.0  # only a simulated vehicle has it; a real ArduPilot answers UNSUPPORTED
SETUP_RETRY_FIRST_S = 1.0  # a lost frame: soon again
SETUP_RETRY_MAX_S = 16.0  # a parameter this firmware lacks: keep saying so, without flooding the log


class Autopilot:
    """Link + telemetry + commands + attitude targets for one ArduCopter."""

    def __init__(self, url: str, target_system: int = 1, max_rate_hz: float = 100.0, signing_key: bytes | None = None,
                 request_cable_truth: bool = False) -> None:
        self.link = MavLink(url, target_system, signing_key=signing_key)
        self.telemetry = Telemetry()
        self.commander = Commander(self.link, self.telemetry)
        self.sender = AttitudeTargetSender(self.link, ThrustMapping(), max_rate_hz)
        self.request_cable_truth = request_cable_truth
        self.clock: ClockOffset | None = None
        self.configured = asyncio.Event()
        self._autopilot_ids = (self.link.target_system, self.link.target_component)
        self._taken = False  # whether the telemetry took the message the link is dispatching
        self.link.callbacks.append(self._update)
        self.streaming = False

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.link.run(), name="mavlink-link")
            tg.create_task(self.sender.run(), name="attitude-target-sender")
            tg.create_task(self._configure_on_connect(), name="autopilot-setup")

    async def _configure_on_connect(self) -> None:
        while True:
            await self.link.connected.wait()
            await self._configure_until_done()
            while self.link.connected.is_set():
                await asyncio.sleep(0.2)
            self.configured.clear()
            self.stop_streaming()

    async def _configure_until_done(self) -> None:
        """Set up, and on failure try again while connected: nothing may fly until setup has succeeded, and a
        lossy radio can eat all three tries of one answer while the link itself stays up."""
        pause_s = SETUP_RETRY_FIRST_S
        while self.link.connected.is_set():
            try:
                await self._configure()
                return
            except CommandError as exc:
                log.warning("autopilot_setup_incomplete", error=str(exc), retry_in_s=pause_s)
            await asyncio.sleep(pause_s)
            pause_s = min(2 * pause_s, SETUP_RETRY_MAX_S)

    async def _configure(self) -> None:
        if not await self.link.wait_connected(10.0):
            raise CommandError("no heartbeat from the autopilot within 10 s")
        for message_id, rate in STREAMS_HZ.items():
            await self.commander.set_message_interval(message_id, rate)
        if self.request_cable_truth:
            with contextlib.suppress(CommandError):
                await self.commander.set_message_interval(mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, CABLE_TRUTH_HZ)
        up = await self.commander.get_param("WPNAV_SPEED_UP")
        dn = await self.commander.get_param("WPNAV_SPEED_DN")
        self.sender.mapping = ThrustMapping(up, dn)
        with contextlib.suppress(CommandError):
            self.clock = await self.commander.timesync()
        log.info("autopilot_configured", wpnav_speed_up_cm_s=up, wpnav_speed_dn_cm_s=dn,
                 clock_offset_ms=None if self.clock is None else self.clock.offset_ns / 1e6)
        self.configured.set()

    @classmethod
    def from_config(cls, config: MavlinkConfig, request_cable_truth: bool = False) -> Autopilot:
        return cls(config.connect, config.target_system, config.max_rate_hz, read_signing_key(config.signing_key_file),
                   request_cable_truth)

    def _update(self, msg: Any) -> None:
        self._taken = self.telemetry.update(msg, self._autopilot_ids)

    def subscribe(self, listener: TelemetryListener) -> None:
        """`listener(msg, telemetry)` after each of the autopilot's messages the telemetry took (in the link's
        reader): never another system's, never a NaN pose."""
        self.link.callbacks.append(lambda m: listener(m, self.telemetry) if self._taken else None)

    def stream(self, target: AttitudeTarget) -> None:
        """Send an attitude target now (rate-limited); the caller decides whether it may."""
        self.streaming = True
        self.sender.submit(target)

    def stop_streaming(self) -> None:
        """Stop at once: a pending target is dropped. ArduCopter levels after GUID_TIMEOUT by itself."""
        self.streaming = False
        self.sender.clear()

    def param_cache(self) -> dict[str, Any]:
        m = self.sender.mapping
        return {"WPNAV_SPEED_UP": m.speed_up_cm_s, "WPNAV_SPEED_DN": m.speed_dn_cm_s}


def read_signing_key(path: str | None, where: str = "[mavlink] signing_key_file") -> bytes | None:
    """The 32-byte key from a file holding it raw or as 64 hex digits; ConfigError naming the file (and
    where it was given)."""
    if path is None:
        return None
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{where}: {path}: {exc.strerror or exc}") from None
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise ConfigError(f"{where}: {path}: need 32 raw bytes or 64 hex digits, got {len(raw)} bytes")
