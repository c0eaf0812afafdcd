"""The MAVLink 2 link to the autopilot: reading, writing, heartbeat and reconnect as cancellable tasks.

`MavLink.run()` keeps a connection open (capped exponential backoff after a loss) and, while connected,
runs a reader, a writer and a 1 Hz heartbeat in one TaskGroup. We speak as an onboard controller
(MAV_TYPE_ONBOARD_CONTROLLER, component 191) with the vehicle's system id, so ArduPilot routes us but
never mistakes our heartbeat for the ground station's (its GCS failsafe watches SYSID_MYGCS, 255).
The autopilot counts as alive while any valid message from it arrived within `AUTOPILOT_TIMEOUT_S`.

Messages fan out to `on_message` callbacks and to waiters (`expect`), which the command and mission code
use to await an answer registered before the request goes out, so no answer is missed.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.logs import get_logger
from cableflight.mavlink.transport import Endpoint, Transport, open_transport, parse_endpoint

__all__ = ["AUTOPILOT_TIMEOUT_S", "LinkState", "MavLink", "Waiter", "signing_timestamp"]

log = get_logger("cableflight.mavlink")
Message = Any
# ArduPilot sends its heartbeat at 1 Hz and telemetry faster: 3 s of silence is a lost link, not jitter.
AUTOPILOT_TIMEOUT_S = 3.0
HEARTBEAT_PERIOD_S = 1.0
BACKOFF_START_S, BACKOFF_MAX_S = 0.25, 5.0
SEND_QUEUE_FRAMES = 256  # bounded; a full queue drops the oldest frame (stale targets are worthless)
ONBOARD_COMPONENT = mav.MAV_COMP_ID_ONBOARD_COMPUTER


class LinkState(Enum):
    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    CONNECTED = "connected"


@dataclass(eq=False)
class Waiter:
    """A pending expectation: the first message that satisfies `match` completes `future`."""

    match: Callable[[Message], bool]
    future: asyncio.Future[Message] = field(default_factory=lambda: asyncio.get_running_loop().create_future())

    async def wait(self, timeout_s: float) -> Message | None:
        """The matching message, or None after timeout_s."""
        # asyncio.timeout, not wait_for: on 3.11, wait_for can swallow a cancellation that arrives as the
        # awaited future completes, leaving a task that was told to stop still running.
        try:
            async with asyncio.timeout(timeout_s):
                return await asyncio.shield(self.future)
        except TimeoutError:
            return None


def signing_timestamp() -> int:
    """Now in MAVLink 2 signing's clock: units of 10 us since 2015-01-01 UTC (a signed stream's timestamps
    must not go back, and a peer refuses ones a minute behind its own)."""
    return int((time.time() - 1420070400) * 1e5)


class MavLink:
    """One link to one autopilot (system `target_system`, component 1)."""

    def __init__(self, url: str | Endpoint, target_system: int = 1, source_component: int = ONBOARD_COMPONENT,
                 signing_key: bytes | None = None) -> None:
        self.endpoint = parse_endpoint(url) if isinstance(url, str) else url
        self.target_system, self.target_component = target_system, mav.MAV_COMP_ID_AUTOPILOT1
        self.source_system, self.source_component = target_system, source_component
        self.signing_key = signing_key
        self.state = LinkState.DISCONNECTED
        self.connected = asyncio.Event()
        self.last_autopilot_s = -float("inf")
        self.autopilot_heartbeat: Message | None = None
        self.callbacks: list[Callable[[Message], None]] = []
        self._waiters: set[Waiter] = set()
        # (frame, called with the monotonic time once the frame is written to the transport, or None)
        self._transport: Transport | None = None  # while connected
        self._queue: asyncio.Queue[tuple[bytes, Callable[[float], None] | None]] = asyncio.Queue(SEND_QUEUE_FRAMES)
        self._codec = self._new_codec()
        self.stats = {"received": 0, "bad": 0, "sent": 0, "dropped": 0, "reconnects": 0}

    def _new_codec(self) -> Any:
        codec = mav.MAVLink(None, srcSystem=self.source_system, srcComponent=self.source_component)
        codec.robust_parsing = True
        if self.signing_key is not None:
            codec.signing.secret_key = self.signing_key
            codec.signing.sign_outgoing = True
            codec.signing.link_id = 1
            codec.signing.timestamp = signing_timestamp()
        return codec

    # ---- state ----------------------------------------------------------------------------------------

    @property
    def autopilot_alive(self) -> bool:
        return time.monotonic() - self.last_autopilot_s < AUTOPILOT_TIMEOUT_S

    def expect(self, match: Callable[[Message], bool]) -> Waiter:
        """Register interest before sending the request, then `await waiter.wait(timeout)`."""
        waiter = Waiter(match)
        self._waiters.add(waiter)
        waiter.future.add_done_callback(lambda _f: self._waiters.discard(waiter))
        return waiter

    def cancel(self, waiter: Waiter) -> None:
        if not waiter.future.done():
            waiter.future.cancel()

    # ---- sending --------------------------------------------------------------------------------------

    def send(self, msg: Message, on_written: Callable[[float], None] | None = None) -> None:
        """Queue a message (never blocks); dropped, and counted, only when the link has been down a while.
        on_written gets the time the frame went to the transport (what latency is measured to)."""
        frame = msg.pack(self._codec)
        # Nothing queued ahead of it: straight to a transport that will not block (TCP, UDP), saving the hop
        # through the writer task (1.7 ms at the median on the daemon's busy loop); order is kept.
        if self._transport is not None and self._queue.empty():
            try:
                written = self._transport.write_nowait(frame)
            except OSError:
                written = False  # the writer task meets the error too, and the link reconnects
            if written:
                self._written(on_written)
                return
        if self._queue.full():
            self._queue.get_nowait()
            self.stats["dropped"] += 1
        self._queue.put_nowait((frame, on_written))

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(mav.MAVLink_command_long_message(self.target_system, self.target_component, command, confirmation,
                                                   *p))

    # ---- the tasks ------------------------------------------------------------------------------------

    async def run(self) -> None:
        """Connect, serve, and reconnect after any loss until cancelled."""
        backoff = BACKOFF_START_S
        failures = 0
        while True:
            self.state = LinkState.CONNECTING
            try:
                transport = await open_transport(self.endpoint)
            except OSError as exc:
                # The first failure loud, the repeats quiet: a vehicle still booting is not news every second.
                report = log.warning if failures == 0 else log.debug
                report("link_connect_failed", endpoint=str(self.endpoint), error=str(exc), retry_s=backoff,
                       failures=failures + 1)
                failures += 1
                self.state = LinkState.DISCONNECTED
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, BACKOFF_MAX_S)
                continue
            backoff, failures = BACKOFF_START_S, 0
            await self._serve(transport)
            self.stats["reconnects"] += 1
            await asyncio.sleep(BACKOFF_START_S)

    async def _serve(self, transport: Transport) -> None:
        while not self._queue.empty():  # what was queued while down is stale: never send old targets late
            self._queue.get_nowait()
        self.state = LinkState.CONNECTED
        self._transport = transport
        self.connected.set()
        log.info("link_connected", endpoint=str(self.endpoint))
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._reader(transport), name="mavlink-reader")
                tg.create_task(self._writer(transport), name="mavlink-writer")
                tg.create_task(self._heartbeat(), name="mavlink-heartbeat")
        except* (ConnectionError, OSError) as group:
            log.warning("link_lost", endpoint=str(self.endpoint), error=str(group.exceptions[0]))
        finally:
            self._transport = None
            self.connected.clear()
            self.state = LinkState.DISCONNECTED
            await transport.close()

    async def _reader(self, transport: Transport) -> None:
        codec = mav.MAVLink(None)
        codec.robust_parsing = True
        if self.signing_key is not None:
            codec.signing.secret_key = self.signing_key
        while True:
            data = await transport.read()
            for msg in codec.parse_buffer(data) or []:
                self._dispatch(msg)

    def _dispatch(self, msg: Message) -> None:
        if msg.get_type() == "BAD_DATA":
            self.stats["bad"] += 1
            return
        self.stats["received"] += 1
        if msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == self.target_component:
            self.last_autopilot_s = time.monotonic()
            if msg.get_type() == "HEARTBEAT":
                self.autopilot_heartbeat = msg
        for callback in self.callbacks:
            callback(msg)
        for waiter in list(self._waiters):
            if not waiter.future.done() and waiter.match(msg):
                waiter.future.set_result(msg)

    async def _writer(self, transport: Transport) -> None:
        while True:
            frame, on_written = await self._queue.get()
            await transport.write(frame)
            self._written(on_written)

    def _written(self, on_written: Callable[[float], None] | None) -> None:
        self.stats["sent"] += 1
        if on_written is not None:
            on_written(time.monotonic())

    async def _heartbeat(self) -> None:
        while True:
            self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                    mav.MAV_STATE_ACTIVE, 3))
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    async def wait_connected(self, timeout_s: float) -> bool:
        """True once the transport is up and the autopilot has spoken, within timeout_s."""
        deadline = time.monotonic() + timeout_s
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self.connected.wait()
            while not self.autopilot_alive and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
        return self.connected.is_set() and self.autopilot_alive
