"""Byte transports for MAVLink, from the connection URLs users write (as MAVProxy and pymavlink take them):
`tcp:HOST:PORT` (SITL's 5760), `udpin:HOST:PORT` (listen; answer whoever sent last), `udpout:HOST:PORT`,
and a serial device `/dev/ttyTHS0,921600` (or `serial:/dev/ttyUSB0:57600`). TCP and UDP are asyncio;
a serial port blocks, so it is read and written in a thread.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass
from typing import Any, Protocol

from cableflight.errors import CableflightError

__all__ = ["Endpoint", "LinkError", "Transport", "open_transport", "parse_endpoint"]

READ_BYTES = 65536
UDP_QUEUE_DATAGRAMS = 1024  # bounded: a stalled reader drops the oldest datagrams, never grows memory
DEFAULT_BAUD = 921600
CLOSE_TIMEOUT_S = 1.0  # a peer that never acknowledges the close must not hold up a reconnect


class LinkError(CableflightError):
    """A connection URL that cannot be parsed or opened (the message names it)."""


@dataclass(frozen=True, slots=True)
class Endpoint:
    scheme: str  # "tcp", "udpin", "udpout", "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        return f"{self.device},{self.baud}" if self.scheme == "serial" else f"{self.scheme}:{self.host}:{self.port}"


def parse_endpoint(url: str) -> Endpoint:
    """An Endpoint from a URL as users write it; LinkError naming the URL when it is not one."""
    text = url.strip()
    if text.startswith("/") or text.startswith("serial:"):
        return _parse_serial(text.removeprefix("serial:"), url)
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in ("tcp", "udpin", "udpout", "udp"):
        raise LinkError(f"{url!r}: not a connection URL (tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, "
                        "or a serial device /dev/ttyX,BAUD)")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(f"{url!r}: missing HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"{url!r}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536:
        raise LinkError(f"{url!r}: port {port} out of range")
    return Endpoint("udpin" if scheme == "udp" else scheme, host, port)


def _parse_serial(text: str, url: str) -> Endpoint:
    """`/dev/X`, `/dev/X,BAUD` or `/dev/X:BAUD` (the last separator after the device name)."""
    cut = max(text.rfind(","), text.rfind(":"))
    device, baud_text = (text[:cut], text[cut + 1:]) if cut > 0 else (text, "")
    try:
        baud = int(baud_text) if baud_text else DEFAULT_BAUD
    except ValueError:
        raise LinkError(f"{url!r}: baud rate {baud_text!r} is not a number") from None
    if baud <= 0:
        raise LinkError(f"{url!r}: baud rate must be positive")
    return Endpoint("serial", device=device, baud=baud)


NOWAIT_BUFFER_BYTES = 16 << 10  # more unsent than this in the socket's buffer: writes queue and wait


class Transport(Protocol):
    async def read(self) -> bytes: ...

    async def write(self, data: bytes) -> None: ...

    def write_nowait(self, data: bytes) -> bool:
        """Write now if that cannot block (False: use write)."""
        ...

    async def close(self) -> None: ...


class _Tcp:
    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._reader, self._writer = reader, writer

    async def read(self) -> bytes:
        data = await self._reader.read(READ_BYTES)
        if not data:
            raise ConnectionError("connection closed by the peer")
        return data

    async def write(self, data: bytes) -> None:
        self._writer.write(data)
        await self._writer.drain()

    def write_nowait(self, data: bytes) -> bool:
        if self._writer.transport.get_write_buffer_size() > NOWAIT_BUFFER_BYTES or self._writer.is_closing():
            return False  # the kernel is not taking bytes: let write() wait for drain
        self._writer.write(data)
        return True

    async def close(self) -> None:
        self._writer.close()
        with contextlib.suppress(ConnectionError, OSError, TimeoutError):
            async with asyncio.timeout(CLOSE_TIMEOUT_S):
                await self._writer.wait_closed()


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.queue: asyncio.Queue[bytes] = asyncio.Queue(UDP_QUEUE_DATAGRAMS)
        self.peer: Any = None
        self.error: Exception | None = None

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.peer = addr
        if self.queue.full():
            self.queue.get_nowait()
        self.queue.put_nowait(data)

    def error_received(self, exc: Exception) -> None:
        self.error = exc


class _Udp:
    def __init__(self, transport: asyncio.DatagramTransport, protocol: _Datagrams, listening: bool) -> None:
        self._transport, self._protocol, self._listening = transport, protocol, listening

    async def read(self) -> bytes:
        return await self._protocol.queue.get()

    async def write(self, data: bytes) -> None:
        self.write_nowait(data)

    def write_nowait(self, data: bytes) -> bool:
        if self._listening:
            if self._protocol.peer is not None:  # udpin answers whoever spoke last, as MAVProxy does
                self._transport.sendto(data, self._protocol.peer)
        else:
            self._transport.sendto(data)
        return True

    async def close(self) -> None:
        self._transport.close()


class _Serial:
    def __init__(self, port: Any) -> None:
        self._port = port

    async def read(self) -> bytes:
        while True:
            data: bytes = await asyncio.to_thread(self._port.read, READ_BYTES)
            if data:
                return data

    async def write(self, data: bytes) -> None:
        await asyncio.to_thread(self._port.write, data)

    def write_nowait(self, data: bytes) -> bool:
        return False  # a UART write blocks for the bytes' time on the wire: only from the writer's thread

    async def close(self) -> None:
        await asyncio.to_thread(self._port.close)


async def open_transport(endpoint: Endpoint) -> Transport:
    """Open the endpoint; OSError (refused, no device) propagates for the caller's reconnect policy."""
    loop = asyncio.get_running_loop()
    if endpoint.scheme == "tcp":
        return _Tcp(*await asyncio.open_connection(endpoint.host, endpoint.port))
    if endpoint.scheme in ("udpin", "udpout"):
        listening = endpoint.scheme == "udpin"
        where = (endpoint.host, endpoint.port)
        if listening:
            transport, protocol = await loop.create_datagram_endpoint(_Datagrams, local_addr=where)
        else:
            transport, protocol = await loop.create_datagram_endpoint(_Datagrams, remote_addr=where)
        return _Udp(transport, protocol, listening)
    import serial

    try:
        # A short read timeout so a thread read returns and cancellation is honoured within 0.1 s.
        port = await asyncio.to_thread(serial.Serial, endpoint.device, endpoint.baud, timeout=0.1)
    except serial.SerialException as exc:
        raise OSError(str(exc)) from None
    return _Serial(port)
