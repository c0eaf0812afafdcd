"""The simulated ArduCopter on TCP, where ArduPilot SITL listens (5760): any MAVLink client can fly it.

One asyncio task steps the physics in fixed steps of sim time, `speedup` times faster than the wall
clock, and sends the telemetry streams to every connected client; each connection's reader answers what
its client sends. Faults (VehicleFaults) are applied here, on the wire: dropped, delayed and corrupted
frames.

MAVLink 2 signing is per link, as ArduPilot's GCS_Signing does it: once a key is set (at start, or by a
SETUP_SIGNING any link may send while it is accepted; an all-zero key and timestamp clear it), every
frame going out is signed and every frame coming in without a good signature is dropped, but for
RADIO_STATUS and RADIO. ArduPilot also takes unsigned frames on its first serial port (USB on a flight
controller, 5760 in its SITL); this vehicle's port stands for a telemetry port, where it does not.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.logs import get_logger
from cableflight.mavlink.link import signing_timestamp
from cableflight.sim.vehicle import SimulatedCopter

__all__ = ["SitlServer"]

log = get_logger("cableflight.sitl")
STEP_S = 0.01  # the autopilot's loop and the physics advance in 10 ms of sim time
WALL_TICK_S = 0.005
MAX_STEPS_PER_TICK = 50
CLOSE_TIMEOUT_S = 1.0
READ_BYTES = 65536
MAX_BUFFERED_BYTES = 1 << 20  # a client that stops reading is dropped, not buffered without end


# What ArduPilot takes unsigned on a signed link (GCS_Signing.cpp, accept_list): a radio's own reports.
ACCEPTED_UNSIGNED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})


def _accept_unsigned(_codec: Any, msg_id: int) -> bool:
    return msg_id in ACCEPTED_UNSIGNED


@dataclass(eq=False)
class _Client:
    writer: asyncio.StreamWriter
    link_id: int
    link: Any = field(default=None)

    def __post_init__(self) -> None:
        self.link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.link.robust_parsing = True

    def sign_with(self, key: bytes | None) -> None:
        signing = self.link.signing
        signing.secret_key = key
        signing.sign_outgoing = key is not None
        signing.link_id = self.link_id
        signing.allow_unsigned_callback = _accept_unsigned if key is not None else None
        if key is not None and not signing.timestamp:
            signing.timestamp = signing_timestamp()


class SitlServer:
    """Serve `vehicle` on host:port until cancelled; `speedup` > 1 runs sim time faster than the wall."""

    def __init__(self, vehicle: SimulatedCopter, host: str = "127.0.0.1", port: int = 5760,
                 speedup: float = 1.0, signing_key: bytes | None = None) -> None:
        self.vehicle, self.host, self.port, self.speedup = vehicle, host, port, speedup
        self.signing_key = signing_key
        self.rejected_unsigned = 0  # frames dropped for a missing or bad signature
        self._links = 0
        self._clients: set[_Client] = set()
        self._server: asyncio.Server | None = None
        self.ready = asyncio.Event()

    @property
    def bound_port(self) -> int:
        """The port actually listened on (useful with port 0)."""
        if self._server is None:
            raise RuntimeError("the server is not listening yet (await ready first)")
        return int(self._server.sockets[0].getsockname()[1])

    async def run(self) -> None:
        """Listen and step until cancelled."""
        self._server = await asyncio.start_server(self._serve, self.host, self.port)
        log.info("sitl_listening", host=self.host, port=self.bound_port, speedup=self.speedup)
        self.ready.set()
        try:
            await self._physics()
        finally:
            # Not Server.wait_closed(): on 3.11 it waits for every client to hang up, which a client that
            # is itself being torn down may never do.
            self._server.close()
            for client in list(self._clients):
                client.writer.close()

    def disconnect_all(self) -> None:
        """Drop every client's connection (a fault for tests: the cable pulled out)."""
        for client in list(self._clients):
            client.writer.close()

    async def _physics(self) -> None:
        start_wall, start_sim = time.monotonic(), self.vehicle.now_s
        while True:
            target = start_sim + (time.monotonic() - start_wall) * self.speedup
            for _ in range(MAX_STEPS_PER_TICK):
                if self.vehicle.now_s + STEP_S > target + 1e-9:
                    break
                self.vehicle.step(STEP_S)
                self._broadcast(self.vehicle.due())
            else:
                # Behind the wall clock (a busy machine, a high speedup): run slower than asked rather
                # than starve the clients' readers, as SITL does.
                start_wall, start_sim = time.monotonic(), self.vehicle.now_s
            await asyncio.sleep(WALL_TICK_S)

    def set_signing_key(self, key: bytes | None) -> None:
        """Sign every link with this key from now on (None: unsigned), as SETUP_SIGNING does."""
        self.signing_key = key
        for client in self._clients:
            client.sign_with(key)
        log.info("sitl_signing", enabled=key is not None)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._links += 1
        client = _Client(writer, self._links % 256)
        client.sign_with(self.signing_key)
        self._clients.add(client)
        peer = writer.get_extra_info("peername")
        log.info("sitl_client_connected", peer=str(peer))
        try:
            while data := await reader.read(READ_BYTES):
                for msg in client.link.parse_buffer(data) or []:
                    if msg.get_type() == "BAD_DATA":
                        if "signature" in str(getattr(msg, "reason", "")):
                            self.rejected_unsigned += 1
                        continue
                    if msg.get_type() == "SETUP_SIGNING":
                        self._setup_signing(msg)
                        continue
                    self._send(client, self.vehicle.receive(msg))
        except (ConnectionError, OSError):
            pass
        finally:
            self._clients.discard(client)
            writer.close()
            with contextlib.suppress(ConnectionError, OSError, TimeoutError):
                async with asyncio.timeout(CLOSE_TIMEOUT_S):
                    await writer.wait_closed()
            log.info("sitl_client_disconnected", peer=str(peer))

    def _setup_signing(self, msg: Any) -> None:
        key = bytes(msg.secret_key)
        cleared = not any(key) and msg.initial_timestamp == 0
        self.set_signing_key(None if cleared else key)
        if not cleared:
            for client in self._clients:
                client.link.signing.timestamp = max(client.link.signing.timestamp, int(msg.initial_timestamp))

    def _broadcast(self, messages: list[Any]) -> None:
        for client in list(self._clients):
            self._send(client, messages)

    def _send(self, client: _Client, messages: list[Any]) -> None:
        faults, rng = self.vehicle.faults, self.vehicle.rng
        for msg in messages:
            if faults.drop_probability and rng.random() < faults.drop_probability:
                continue
            frame = bytearray(msg.pack(client.link))
            if faults.corrupt_probability and rng.random() < faults.corrupt_probability:
                frame[int(rng.integers(1, len(frame)))] ^= 0xFF
            if self.vehicle.now_s < faults.line_noise_until_s:
                frame = _garbled(frame, rng)
            if faults.delay_s > 0:
                asyncio.get_running_loop().call_later(faults.delay_s, self._write, client, bytes(frame))
            else:
                self._write(client, bytes(frame))

    def _write(self, client: _Client, frame: bytes) -> None:
        transport = client.writer.transport
        if transport.is_closing():
            return
        if transport.get_write_buffer_size() > MAX_BUFFERED_BYTES:
            log.warning("sitl_client_too_slow", buffered=transport.get_write_buffer_size())
            client.writer.close()
            return
        client.writer.write(frame)


def _garbled(frame: bytearray, rng: np.random.Generator) -> bytearray:
    """What a noisy line makes of a frame: cut short, a bad CRC, or run into random bytes (a quarter each;
    a quarter pass intact)."""
    kind = int(rng.integers(4))
    if kind == 0:
        return frame[: int(rng.integers(1, len(frame)))]
    if kind == 1:
        frame[-1] ^= 0x5A  # the CRC's high byte (unsigned frames end in it)
        return frame
    if kind == 2:
        return bytearray(rng.integers(0, 256, int(rng.integers(4, 64)), dtype=np.uint8).tobytes()) + frame
    return frame
