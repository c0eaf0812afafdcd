"""systemd's notify protocol (Type=notify, WatchdogSec): READY=1, WATCHDOG=1, STATUS=... over a datagram.

Written from sd_notify(3): the message goes to the AF_UNIX datagram socket named by $NOTIFY_SOCKET (a path,
or '@' for the abstract namespace); without it (not under systemd) every call is a no-op. The watchdog
interval is $WATCHDOG_USEC; pinging at half of it is what sd_watchdog_enabled(3) advises.
"""

from __future__ import annotations

import os
import socket

__all__ = ["Notifier"]


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address: str | None = ("\0" + address[1:]) if address.startswith("@") else (address or None)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_interval_s: float | None = int(usec) / 2e6 if usec.isdigit() and mine else None

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, **fields: str | int) -> bool:
        """Send KEY=value lines (READY=1, STATUS=...); False when not under systemd or the send failed."""
        if self.address is None:
            return False
        message = "\n".join(f"{k.upper()}={v}" for k, v in fields.items()).encode()
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            try:
                sock.sendto(message, self.address)
            except OSError:
                return False  # systemd went away; the daemon carries on (it is not its job to die here)
        return True

    def ready(self, status: str) -> bool:
        return self.notify(ready=1, status=status)

    def watchdog(self) -> bool:
        return self.notify(watchdog=1)

    def status(self, text: str) -> bool:
        return self.notify(status=text)
