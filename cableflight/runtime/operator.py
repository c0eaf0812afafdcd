"""The operator's channel: a Unix socket that takes one command per line and answers one JSON line.

`cableflight ctl start|stop|resume|status` is the client. Only the operator starts, resumes or stops a
flight, so this is the only way those events enter the mission (besides `--auto-start` in a dry run).
The socket is created owner and group only (0660, from its bind on): who may command the vehicle is a
file permission.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from cableflight.errors import CableflightError

__all__ = ["COMMANDS", "OperatorServer", "bind_unix_socket", "send_command"]

COMMANDS = ("start", "stop", "resume", "status")
MAX_LINE = 256
Handler = Callable[[str], Awaitable[dict[str, Any]]]


SOCKET_UMASK = 0o117  # the socket is born rw for owner and group, nothing for others


def bind_unix_socket(path: Path) -> socket.socket:
    """A Unix socket bound at path with mode 0660 from the start: a chmod after bind left a moment in which
    anyone could connect (and send `start`). The umask is the process's, so it is changed only around the
    bind itself, which does not yield."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    previous = os.umask(SOCKET_UMASK)
    try:
        sock.bind(str(path))
    except OSError:
        sock.close()
        raise
    finally:
        os.umask(previous)
    return sock


class OperatorServer:
    def __init__(self, path: Path, handler: Handler) -> None:
        self.path, self.handler = path, handler
        self.ready = asyncio.Event()

    async def run(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()  # a socket left by a killed daemon
        server = await asyncio.start_unix_server(self._serve, sock=bind_unix_socket(self.path), limit=MAX_LINE)
        self.ready.set()
        try:
            async with server:
                await server.serve_forever()
        finally:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            async with asyncio.timeout(5.0):
                line = await reader.readline()
            command = line.decode("utf-8", errors="replace").strip()
            if command not in COMMANDS:
                reply: dict[str, Any] = {"ok": False, "error": f"unknown command {command[:40]!r} "
                                                                f"(one of {', '.join(COMMANDS)})"}
            else:
                reply = await self.handler(command)
            writer.write((json.dumps(reply) + "\n").encode())
            await writer.drain()
        except (TimeoutError, ConnectionError, ValueError, asyncio.LimitOverrunError):
            pass  # a client that hangs, vanishes or sends a flood gets nothing
        finally:
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()


async def send_command(path: Path, command: str, timeout_s: float = 10.0) -> dict[str, Any]:
    """The client side; CableflightError with the socket's name when the daemon is not there."""
    try:
        async with asyncio.timeout(timeout_s):
            reader, writer = await asyncio.open_unix_connection(str(path))
            writer.write(f"{command}\n".encode())
            await writer.drain()
            line = await reader.readline()
            writer.close()
    except (FileNotFoundError, ConnectionRefusedError):
        raise CableflightError(f"{path}: no daemon listening (is cableflight running?)") from None
    except PermissionError:
        raise CableflightError(f"{path}: permission denied (join the daemon's group)") from None
    except TimeoutError:
        raise CableflightError(f"{path}: the daemon did not answer in {timeout_s:g} s") from None
    try:
        reply: dict[str, Any] = json.loads(line)
    except json.JSONDecodeError:
        raise CableflightError(f"{path}: unreadable answer {line[:60]!r}") from None
    return reply
