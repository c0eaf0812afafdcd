"""A recording played back as a live source: paced in real time (or `speed` times faster), from an offset.

Events are delivered in batches every `batch_ms` of recording time, each when its time has come on the
wall clock, so the daemon and the estimator see a file as they would see the camera; each says the stream is
complete up to its edge (an empty one too). Lateness (the
consumer was slow) is caught up without skipping: what is due goes in one larger batch, and `lag_s` says
how late the last one was. With `loop` the recording starts over when it ends, its times shifted on by
its span (and a batch period), so the stream runs on for as long as the consumer does: a soak's load.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import numpy as np

from cableflight.events.types import EventArray

__all__ = ["ReplaySource"]


class ReplaySource:
    def __init__(self, events: EventArray, on_events: Callable[[EventArray, int], None], speed: float = 1.0,
                 start_offset_s: float = 0.0, batch_ms: float = 1.0, loop: bool = False) -> None:
        if speed <= 0:
            raise ValueError(f"replay speed must be positive, got {speed}")
        self._events, self._on_events = events, on_events
        self.speed, self.batch_us = speed, max(1, round(batch_ms * 1000))
        t0 = int(events["t"][0]) if len(events) else 0
        self.start_us = t0 + round(start_offset_s * 1e6)
        self.loop = loop and len(events) > 0
        self.delivered = 0
        self.laps = 0  # times the recording started over
        self.lag_s = 0.0
        self.done = asyncio.Event()

    async def run(self) -> None:
        # A field of a structured array is a strided view: searchsorted would copy all of it on every call
        # (4 ms for 23 M events, once per 1 ms batch). One contiguous copy up front.
        t = np.ascontiguousarray(self._events["t"])
        lap_us = int(t[-1]) - int(t[0]) + self.batch_us if len(t) else 0
        lo = int(np.searchsorted(t, self.start_us))
        wall0 = time.monotonic()
        edge = self.start_us
        shift = 0  # the current lap's offset from the file's own times
        while lo < len(t):
            edge += self.batch_us
            due = wall0 + (edge - self.start_us) / 1e6 / self.speed
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            else:
                # Behind: everything whose time has come goes in one batch (1 ms batches cost more than 1 ms
                # each when the loop is busy, and the lag would only grow), and the loop still gets its turn.
                self.lag_s = -wait
                edge = max(edge, self.start_us + int((time.monotonic() - wall0) * self.speed * 1e6))
                await asyncio.sleep(0)
            hi = int(np.searchsorted(t, edge - shift))
            # Every event before the edge is in: say so, events or none; looping, no further than the next
            # lap's first event (an edge run ahead to catch up can pass where the next lap starts).
            through = edge - 1 if not self.loop else min(edge, int(t[0]) + shift + lap_us) - 1
            self._deliver(lo, hi, shift, through)
            lo = hi
            if lo >= len(t) and self.loop:
                lo, shift = 0, shift + lap_us
                self.laps += 1
        self.done.set()

    def _deliver(self, lo: int, hi: int, shift: int, complete_through_us: int) -> None:
        batch = self._events[lo:hi]
        if shift and hi > lo:
            batch = batch.copy()
            batch["t"] += shift
        self._on_events(batch, complete_through_us)
        self.delivered += hi - lo
