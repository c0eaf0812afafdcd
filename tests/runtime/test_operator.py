"""The operator's socket: one command a line, one JSON answer, and only owner and group may connect."""

from __future__ import annotations

import asyncio
import os
import stat
from pathlib import Path
from typing import Any

import pytest

from cableflight.errors import CableflightError
from cableflight.runtime.operator import OperatorServer, bind_unix_socket, send_command


async def _serving(path: Path, body: Any) -> list[str]:
    asked: list[str] = []

    async def handler(command: str) -> dict[str, Any]:
        asked.append(command)
        return {"ok": True, "command": command}

    server = OperatorServer(path, handler)
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(server.run())
        await server.ready.wait()
        try:
            await body()
        finally:
            task.cancel()
    return asked


def test_the_socket_is_0660_the_moment_it_is_bound_whatever_the_umask(tmp_path: Path) -> None:
    # Nothing between the bind and this stat could have changed the mode: no window for another user.
    path = tmp_path / "op.sock"
    previous = os.umask(0)
    try:
        sock = bind_unix_socket(path)
        try:
            assert stat.S_IMODE(path.stat().st_mode) == 0o660 and stat.S_ISSOCK(path.stat().st_mode)
        finally:
            sock.close()
        assert os.umask(0) == 0  # the process's umask is as it was
    finally:
        os.umask(previous)


def test_the_server_listens_on_such_a_socket_and_leaves_the_umask_alone(tmp_path: Path) -> None:
    path = tmp_path / "op.sock"
    previous = os.umask(0)
    try:
        async def body() -> None:
            assert stat.S_IMODE(path.stat().st_mode) == 0o660
            assert os.umask(0) == 0  # the server put the process's umask back (0, as set above)

        asyncio.run(_serving(path, body))
    finally:
        os.umask(previous)


def test_commands_are_answered_and_unknown_ones_named(tmp_path: Path) -> None:
    path = tmp_path / "op.sock"
    replies: list[dict[str, Any]] = []

    async def body() -> None:
        replies.append(await send_command(path, "status"))
        replies.append(await send_command(path, "launch"))

    assert asyncio.run(_serving(path, body)) == ["status"]
    assert replies[0] == {"ok": True, "command": "status"}
    assert replies[1]["ok"] is False and "unknown command 'launch'" in replies[1]["error"]
    assert not path.exists()  # removed when the server stops


def test_no_daemon_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CableflightError, match="no daemon listening"):
        asyncio.run(send_command(tmp_path / "nobody.sock", "status"))
