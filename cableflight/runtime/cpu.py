"""CPU time of a process by pid, from the kernel's accounting: a run can say what each of its parts cost."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["process_cpu_s"]

_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def process_cpu_s(pid: int | None) -> float | None:
    """User plus system CPU seconds the process has used (all its threads), or None when it is gone or
    the kernel does not say (no /proc)."""
    if pid is None:
        return None
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()  # the command name, in parentheses, may hold spaces
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS
