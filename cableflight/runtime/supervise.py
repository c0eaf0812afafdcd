"""Restart policy for the daemon's long-running parts (worker process, camera, link), and a mailbox.

`RestartPolicy` is pure: given how a run ended it says whether to restart and after how long (capped
exponential backoff that resets once a run lasted `stable_s`), so the decision is tested without clocks.
`Mailbox` keeps only the newest value: the control loop reads the latest estimate and never waits on it.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Generic, TypeVar

__all__ = ["Mailbox", "RestartPolicy"]

T = TypeVar("T")


@dataclass
class RestartPolicy:
    first_delay_s: float = 0.5
    max_delay_s: float = 10.0
    stable_s: float = 30.0  # a run this long was healthy: the next failure starts the backoff over
    max_restarts: int | None = None  # None: keep trying (a camera may be plugged back in any time)
    restarts: int = 0
    _delay_s: float = field(default=0.0, init=False)

    def after_run(self, ran_for_s: float) -> float | None:
        """Seconds to wait before the next start, or None to give up."""
        if ran_for_s >= self.stable_s:
            self._delay_s = 0.0
        if self.max_restarts is not None and self.restarts >= self.max_restarts:
            return None
        self._delay_s = self.first_delay_s if self._delay_s == 0.0 else min(2.0 * self._delay_s, self.max_delay_s)
        self.restarts += 1
        return self._delay_s


class Mailbox(Generic[T]):
    """Holds the newest value; `put` never blocks and replaces, `get` waits for one newer than the last taken."""

    def __init__(self) -> None:
        self._value: T | None = None
        self._version = 0
        self._taken = 0
        self._changed = asyncio.Event()
        self.replaced = 0  # values overwritten before anyone took them

    def put(self, value: T) -> None:
        if self._version > self._taken:
            self.replaced += 1
        self._value, self._version = value, self._version + 1
        self._changed.set()

    def latest(self) -> T | None:
        """The newest value, without waiting (None before the first)."""
        return self._value

    async def get(self) -> T:
        while self._version == self._taken:
            self._changed.clear()
            await self._changed.wait()
        self._taken = self._version
        value = self._value
        if value is None:  # only possible if None itself was put
            raise ValueError("the mailbox holds None")
        return value
