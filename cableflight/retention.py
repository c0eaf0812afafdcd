"""What the daemon writes under its state directory stays bounded: the oldest files go first.

A full disk on the companion computer stops the next flight's log (and recording) at the worst moment;
deleting the oldest once the total passes a budget keeps the newest flights, which are the ones asked for.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from pathlib import Path

__all__ = ["free_name", "prune_oldest"]


def free_name(name: Callable[[int], Path], start: int) -> tuple[Path, int]:
    """The first name(i), i >= start, that does not exist (two starts in one second share a time stamp;
    a second one must never append to, or overwrite, the first one's files)."""
    i = start
    while name(i).exists():
        i += 1
    return name(i), i


def prune_oldest(directory: Path, pattern: str, keep_bytes: int, current: Collection[Path]) -> list[Path]:
    """Delete the oldest files matching `pattern` (by modification time) while all of them pass
    `keep_bytes`; never one in `current`. Returns what was deleted."""
    files = sorted(directory.glob(pattern), key=lambda f: f.stat().st_mtime)
    total = sum(f.stat().st_size for f in files)
    deleted = []
    for old in files:
        if total <= keep_bytes:
            break
        if old in current:
            continue
        total -= old.stat().st_size
        old.unlink(missing_ok=True)
        deleted.append(old)
    return deleted
