"""A spawned helper process (the estimator, the simulated camera) ends with the daemon that spawned it.

A daemon killed by SIGKILL or the OOM killer runs no clean-up: its children would go on estimating and
rendering into shared memory that nobody reads, each holding a core. Under systemd the control group is
reaped; a dry run or a terminal has none, so each child checks for itself on every pass of its loop.
"""

from __future__ import annotations

import os
from collections.abc import Callable

__all__ = ["parent_alive"]


def parent_alive() -> Callable[[], bool]:
    """Called first thing in the child: a check that is False once the parent has died (the child is
    re-parented to init or a subreaper, so its parent pid changes)."""
    parent = os.getppid()
    return lambda: os.getppid() == parent
