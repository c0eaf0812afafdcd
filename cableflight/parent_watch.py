"""A helper process (the estimator, the simulated camera) ends with the daemon that started it.

A daemon killed by SIGKILL or the OOM killer runs no clean-up: its children would go on estimating and
rendering into shared memory that nobody reads, each holding a core. Under systemd the control group is
reaped; a dry run or a terminal has none, so each child checks for itself on every pass of its loop.

A spawned child watches its parent pid (re-parented to init or a subreaper when the daemon dies). A child
forked by multiprocessing's fork server is the server's, not the daemon's, and the server lives as long as
any of its children does (each holds the server's keep-alive pipe): such a child is given the daemon's pid
and watches that process itself, through a pidfd where the kernel has them (Linux 5.3), else by signal 0.
"""

from __future__ import annotations

import contextlib
import os
import select
from collections.abc import Callable

__all__ = ["parent_alive"]


def parent_alive(daemon_pid: int | None = None) -> Callable[[], bool]:
    """Called first thing in the child: a check that is False once the daemon has died. Without a pid the
    daemon is this process's parent."""
    if daemon_pid is None:
        parent = os.getppid()
        return lambda: os.getppid() == parent
    with contextlib.suppress(OSError, AttributeError):
        pidfd = os.pidfd_open(daemon_pid)
        # A pidfd turns readable when its process has exited.
        return lambda: not select.select([pidfd], [], [], 0)[0]
    return lambda: _exists(daemon_pid)


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # there, but another user's
    return True
