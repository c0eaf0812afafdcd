"""Appending a measured table to a page under docs/, with when, where and by which command."""

from __future__ import annotations

import datetime
import os
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def machine() -> str:
    """CPU model, cores, Python and numpy versions."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {sys.version.split()[0]}, numpy {np.__version__}"


def append_section(page: str, title: str, preamble: str, body: str) -> None:
    """Append `## title, <UTC time>` with the machine, the command line and the body to docs/<page>."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    command = " ".join(["python", os.path.relpath(sys.argv[0], ROOT), *sys.argv[1:]])
    with (ROOT / "docs" / page).open("a", encoding="utf-8") as fh:
        fh.write(f"\n## {title}, {stamp}\n\nMachine: {machine()}. Command: `{command}`.\n{preamble}\n\n{body}")
