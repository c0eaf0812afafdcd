"""The live camera as a supervised source: open, stream, and after an unplug or USB error reconnect with
capped backoff, reporting its state; the camera clock is tracked from the transfers as they arrive.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from enum import Enum

from cableflight.events.camera_clock import CameraClock
from cableflight.events.davis import DavisCamera, DavisError
from cableflight.events.types import EventArray
from cableflight.logs import get_logger

__all__ = ["DavisSource", "SourceState"]

log = get_logger("cableflight.davis")
BACKOFF_START_S, BACKOFF_MAX_S = 0.5, 5.0
POLL_S = 0.1


class SourceState(Enum):
    STARTING = "starting"
    STREAMING = "streaming"
    RECONNECTING = "reconnecting"
    STOPPED = "stopped"


class DavisSource:
    """`await source.run()` until cancelled; events go to `on_events` from the reader thread."""

    def __init__(self, open_camera: Callable[[], DavisCamera], on_events: Callable[[EventArray], None],
                 backoff_max_s: float = BACKOFF_MAX_S) -> None:
        self._open_camera, self._on_events = open_camera, on_events
        self.backoff_max_s = backoff_max_s
        self.state = SourceState.STARTING
        self.last_error: str | None = None
        self.reconnects = 0
        self.events_delivered = 0
        self.clock = CameraClock()

    def _deliver(self, events: EventArray) -> None:
        self.clock.observe(int(events["t"][-1]), time.monotonic())
        self.events_delivered += len(events)
        self._on_events(events)

    async def run(self) -> None:
        backoff = BACKOFF_START_S
        failures = 0
        camera: DavisCamera | None = None
        try:
            while True:
                try:
                    camera = await asyncio.to_thread(self._start)
                except DavisError as exc:
                    self._failed(str(exc), failures, backoff)
                    failures += 1
                    await asyncio.sleep(backoff)
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    continue
                if failures or self.state is SourceState.RECONNECTING:
                    self.reconnects += 1
                    log.info("davis_reconnected", reconnects=self.reconnects)
                self.state, backoff, failures = SourceState.STREAMING, BACKOFF_START_S, 0
                while camera.streaming:
                    await asyncio.sleep(POLL_S)
                self._failed(str(camera.error or "reader stopped"), 0, backoff)
                await asyncio.to_thread(camera.stop)
                camera = None
        finally:
            if camera is not None:
                await asyncio.to_thread(camera.stop)
            self.state = SourceState.STOPPED

    def _start(self) -> DavisCamera:
        camera = self._open_camera()
        camera.open()
        camera.configure()
        camera.start(self._deliver)
        return camera

    def _failed(self, error: str, failures: int, retry_s: float) -> None:
        self.state, self.last_error = SourceState.RECONNECTING, error
        # The first failure loud, the retries quiet: a camera left unplugged is not news every second.
        (log.warning if failures == 0 else log.debug)("davis_unavailable", error=error, retry_s=retry_s)
