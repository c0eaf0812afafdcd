"""The simulated ArduCopter on TCP, where ArduPilot SITL listens (5760): any MAVLink client can fly it.

One asyncio task steps the physics in fixed steps of sim time, `speedup` times faster than the wall
clock, and sends the telemetry streams to every connected client; each connection's reader answers what
its client sends. Faults (VehicleFaults) are applied here, on the wire: dropped, delayed and corrupted
frames.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.logs import get_logger
from cableflight.sim.vehicle import SimulatedCopter

__all__ = ["SitlServer"]

log = get_logger("cableflight.sitl")
STEP_S = 0.01  # the autopilot's loop and the physics advance in 10 ms of sim time
WALL_TICK_S = 0.005
MAX_STEPS_PER_TICK = 50
CLOSE_TIMEOUT_S = 1.0
READ_BYTES = 65536
MAX_BUFFERED_BYTES = 1 << 20  # a client that stops reading is dropped, not buffered without end


@dataclass(eq=False)
class _Client:
    writer: asyncio.StreamWriter
    link: Any = field(default=None)

    def __post_init__(self) -> None:
        self.link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.link.robust_parsing = True


class SitlServer:
    """Serve `vehicle` on host:port until cancelled; `speedup` > 1 runs sim time faster than the wall."""

    def __init__(self, vehicle: SimulatedCopter, host: str = "127.0.0.1", port: int = 5760,
                 speedup: float = 1.0) -> None:
        self.vehicle, self.host, self.port, self.speedup = vehicle, host, port, speedup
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

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        client = _Client(writer)
        self._clients.add(client)
        peer = writer.get_extra_info("peername")
        log.info("sitl_client_connected", peer=str(peer))
        try:
            while data := await reader.read(READ_BYTES):
                for msg in client.link.parse_buffer(data) or []:
                    if msg.get_type() == "BAD_DATA":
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
