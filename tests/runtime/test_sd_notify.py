"""sd_notify over a real datagram socket, as systemd listens for it."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from cableflight.runtime.sd_notify import Notifier


def test_ready_watchdog_and_status_reach_the_socket(tmp_path: Path) -> None:
    path = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(path)
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000", "WATCHDOG_PID": str(os.getpid())})
        assert n.enabled and n.watchdog_interval_s == 2.0
        assert n.ready("connected")
        assert server.recv(256) == b"READY=1\nSTATUS=connected"
        assert n.watchdog() and server.recv(256) == b"WATCHDOG=1"


def test_outside_systemd_it_does_nothing() -> None:
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval_s is None and not n.ready("x")
    other = Notifier({"NOTIFY_SOCKET": "/nonexistent/sock", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert other.watchdog_interval_s is None  # the watchdog is for another process
    assert not other.status("x")  # a socket that is gone: reported, not raised
