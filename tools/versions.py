"""Print what the checks are about to run with, and whether it is what constraints.txt locks.

    .venv/bin/python tools/versions.py

One line of versions (python and the packages whose releases have changed a verdict before), then one line
on the lock: every pin matched, or which installed versions differ from it. A difference is reported, not
fatal: the checks still say whether the code passes, and this line says on what.
"""

from __future__ import annotations

import platform
import re
import sys
from importlib import metadata
from pathlib import Path

SHOWN = ("numpy", "scipy", "casadi", "osqp", "pydantic", "pymavlink", "mypy", "ruff", "pytest", "hypothesis")
LOCK = Path(__file__).resolve().parent.parent / "constraints.txt"
_PIN = re.compile(r"^([A-Za-z0-9_.\-]+)==([^\s;#]+)")


def _installed(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def normalised_name(name: str) -> str:
    """A distribution's name as pip compares them (PEP 503: case and runs of -_. folded)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def lock_differences(lock_text: str) -> tuple[int, list[str]]:
    """(pins read, 'name locked -> installed' for each pin the environment does not match)."""
    pins = [m.groups() for line in lock_text.splitlines() if (m := _PIN.match(line.strip()))]
    differences = []
    for name, locked in pins:
        installed = _installed(normalised_name(name))
        if installed != locked:
            differences.append(f"{name} {locked} -> {installed or 'missing'}")
    return len(pins), differences


def main() -> int:
    versions = [f"python {platform.python_version()} ({platform.machine()})"]
    versions += [f"{name} {_installed(name) or 'missing'}" for name in SHOWN]
    print("versions: " + ", ".join(versions))
    if not LOCK.is_file():
        print(f"lock: {LOCK} not found")
        return 0
    count, differences = lock_differences(LOCK.read_text())
    if differences:
        print(f"lock: {len(differences)} of {count} pins in {LOCK.name} differ: " + ", ".join(differences))
    else:
        print(f"lock: all {count} pins in {LOCK.name} match")
    return 0


if __name__ == "__main__":
    sys.exit(main())
