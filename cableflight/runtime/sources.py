"""Where the daemon's events come from (the DAVIS, a replay, the simulated camera) and where they go.

`EventIntake` is the one door: every batch goes into the estimator's ring (which drops the oldest under a
burst and counts it), into the recorder when one is on, and leaves its arrival time, so an estimate can be
traced back to when its newest event reached the host. A source calls `intake` from one thread only
(the DAVIS reader thread, or the event loop), as the ring has one writer.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from cableflight.errors import ConfigError
from cableflight.events.types import EventArray
from cableflight.logs import get_logger

if TYPE_CHECKING:
    from cableflight.config import Config
    from cableflight.estimation.worker import EstimatorWorker
    from cableflight.events.recorder import Recorder
    from cableflight.mavlink.telemetry import TelemetryFeed

__all__ = ["DavisFeed", "EventIntake", "EventSource", "ReplayFeed", "make_source"]

log = get_logger("cableflight.sources")
ARRIVALS_KEPT = 4096  # batches: seconds of DAVIS transfers, far more than an estimate's age
STALE_EVENTS_S = 0.5  # no event for this long: the camera is not streaming


class EventIntake:
    def __init__(self, worker: EstimatorWorker, recorder: Recorder | None = None) -> None:
        self.worker, self.recorder = worker, recorder
        self._arrivals: deque[tuple[int, float]] = deque(maxlen=ARRIVALS_KEPT)  # (newest t_us, host s)
        self._lock = threading.Lock()
        self.events = 0
        self.dropped = 0
        self.last_arrival_s = -math.inf

    def __call__(self, events: EventArray, complete_through_us: int | None = None) -> None:
        """A batch, and (if the source knows) the time its stream is complete through: the estimator's
        update for that time need not wait for a later event."""
        if len(events) == 0:
            if complete_through_us is not None:
                self.worker.write_events(events, complete_through_us)
            return
        now = time.monotonic()
        self.dropped += self.worker.write_events(events, complete_through_us)
        with self._lock:
            self._arrivals.append((int(events["t"][-1]), now))
        self.events += len(events)
        self.last_arrival_s = now
        if self.recorder is not None:
            self.recorder.events(events)

    def arrival_s(self, t_us: int) -> float:
        """When the batch holding the event at t_us reached the host (nan if it is no longer known)."""
        # From the newest batch back: an estimate's newest event is a few batches old, and this runs on every
        # control step under the GIL (an array of all 4096 batches took 0.3 ms a step).
        found = math.nan
        with self._lock:
            for newest_t_us, host_s in reversed(self._arrivals):
                if newest_t_us < t_us:
                    break
                found = host_s
        return found

    def event_age_s(self, now_s: float | None = None) -> float:
        return (time.monotonic() if now_s is None else now_s) - self.last_arrival_s


class EventSource(Protocol):
    name: str
    wants_cable_truth: bool  # a simulated camera renders the vehicle's own cable (CBL_*) when there is one

    async def run(self) -> None: ...

    def healthy(self) -> bool: ...

    def describe(self) -> dict[str, object]: ...

    def subscribe(self, telemetry: TelemetryFeed) -> None:
        """Listen to the autopilot's telemetry, if the source needs it."""

    def event_time_us(self, autopilot_s: float) -> int | None:
        """An autopilot time (just arrived) on the events' clock; None while that is not known."""

    def close(self) -> None: ...


class DavisFeed:
    """The DAVIS 346 over USB; DavisSource reconnects with capped backoff after an unplug."""

    name = "davis"
    wants_cable_truth = False

    def __init__(self, config: Config, intake: EventIntake) -> None:
        from cableflight.events.davis import camera_from_config, find_davis
        from cableflight.events.davis_source import DavisSource

        davis = config.davis
        self.source = DavisSource(lambda: camera_from_config(find_davis(davis.serial), davis), intake)
        self.intake = intake

    async def run(self) -> None:
        await self.source.run()

    def healthy(self) -> bool:
        from cableflight.events.davis_source import SourceState

        return self.source.state is SourceState.STREAMING and self.intake.event_age_s() < STALE_EVENTS_S

    def subscribe(self, telemetry: TelemetryFeed) -> None:
        pass  # the DAVIS needs nothing from the autopilot

    def event_time_us(self, autopilot_s: float) -> int | None:
        return self.camera_us(time.monotonic())  # the message has just arrived

    def close(self) -> None:
        pass  # run() closes the camera as it ends

    def camera_us(self, host_s: float) -> int | None:
        """The camera's clock at a host time, once the clock mapping has been learnt."""
        clock = self.source.clock
        if not clock.ready:
            return None
        # to_host is affine in camera time: invert it from two points.
        a, b = 0, 10_000_000
        ha, hb = float(clock.to_host(a)), float(clock.to_host(b))
        return round(a + (host_s - ha) * (b - a) / (hb - ha))

    def describe(self) -> dict[str, object]:
        s = self.source
        return {"state": s.state.value, "reconnects": s.reconnects, "error": s.last_error}


class ReplayFeed:
    """A recording played as if live (real-time pacing, speed factor)."""

    name = "replay"
    wants_cable_truth = False

    def __init__(self, path: Path, intake: EventIntake, speed: float, loop: bool = False) -> None:
        from cableflight.events.formats import read_events
        from cableflight.events.replay import ReplaySource

        self.source = ReplaySource(read_events(path).events, intake, speed=speed, loop=loop)
        self.intake = intake

    async def run(self) -> None:
        await self.source.run()
        log.info("replay_finished", events=self.source.delivered)
        await asyncio.Event().wait()  # the file is over; the daemon is not: the failsafes see no events

    def healthy(self) -> bool:
        return not self.source.done.is_set() and self.intake.event_age_s() < STALE_EVENTS_S

    def describe(self) -> dict[str, object]:
        return {"delivered": self.source.delivered, "laps": self.source.laps, "lag_s": round(self.source.lag_s, 3)}

    def subscribe(self, telemetry: TelemetryFeed) -> None:
        pass

    def event_time_us(self, autopilot_s: float) -> int | None:
        return None  # the recording's own attitude is not known here: level is assumed

    def close(self) -> None:
        pass


def make_source(config: Config, intake: EventIntake, record: Callable[..., None]) -> EventSource:
    """The source `[daemon] source` names; `record(kind, **fields)` writes to the flight log (the simulated
    camera logs the truth it renders)."""
    d = config.daemon
    if d.source == "davis":
        return DavisFeed(config, intake)
    if d.source == "replay":
        if d.replay_file is None:
            raise ConfigError("[daemon] replay_file: needed with source 'replay'")
        return ReplayFeed(Path(d.replay_file), intake, d.replay_speed, d.replay_loop)
    from cableflight.sim.camera_source import SimCameraFeed  # only a dry run loads the simulator

    return SimCameraFeed(config, intake, record)
