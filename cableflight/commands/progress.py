"""A progress bar for the long commands: tqdm on a terminal, nothing under a pipe or journald."""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["progress"]


class _NullBar:
    def update(self, n: float = 1) -> None:
        """Nothing: not a terminal."""

    def __enter__(self) -> _NullBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def progress(total: int, unit: str, desc: str) -> Any:
    """A tqdm bar on a terminal, nothing when stderr is a pipe or journald."""
    if not sys.stderr.isatty():
        return _NullBar()
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, unit_scale=True, desc=desc, leave=False)
