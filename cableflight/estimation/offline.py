"""Running the estimator over a recorded event array, update by update, as it would run live."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.config import Config
from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.pipeline import CableEstimate, CableEstimator
from cableflight.events.types import EventArray

__all__ = ["EstimateTable", "StageClock", "estimate_recording", "iter_updates"]


class StageClock:
    """A StageTimer on perf_counter_ns that collects per-stage durations in microseconds."""

    def __init__(self, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        self._clock = clock
        self._t = clock()
        self._t_start = self._t
        self.samples: dict[str, list[float]] = defaultdict(list)

    def start(self) -> None:
        """Begin an update."""
        self._t = self._clock()
        self._t_start = self._t

    def stop(self) -> None:
        """End an update: its whole duration is recorded as "total"."""
        self.samples["total"].append((self._clock() - self._t_start) / 1000.0)

    def lap(self, stage: str) -> None:
        """Close the running stage."""
        now = self._clock()
        self.samples[stage].append((now - self._t) / 1000.0)
        self._t = now


def iter_updates(events: EventArray, period_us: int, t_start_us: int | None = None,
                 t_end_us: int | None = None) -> Iterator[tuple[int, EventArray]]:
    """(update time, events since the previous update) on a fixed grid; batches are views."""
    if events.shape[0] == 0 and (t_start_us is None or t_end_us is None):
        return
    t = events["t"]
    first = int(t[0]) if t_start_us is None else t_start_us
    last = int(t[-1]) if t_end_us is None else t_end_us
    times = np.arange(first - first % period_us + period_us, last + period_us, period_us, dtype=np.int64)
    bounds = np.searchsorted(t, times, side="right")
    lo = 0
    for t_now, hi in zip(times.tolist(), bounds.tolist(), strict=True):
        yield t_now, events[lo:hi]
        lo = hi


@dataclass(frozen=True, slots=True)
class EstimateTable:
    """Estimates as columns, one row per update."""

    t_us: npt.NDArray[np.int64]
    phi_L: npt.NDArray[np.float64]
    theta_L: npt.NDArray[np.float64]
    phi_L_dot: npt.NDArray[np.float64]
    theta_L_dot: npt.NDArray[np.float64]
    u_L: npt.NDArray[np.float64]
    v_L: npt.NDArray[np.float64]
    detected: npt.NDArray[np.bool_]
    valid: npt.NDArray[np.bool_]

    @classmethod
    def of(cls, rows: list[CableEstimate]) -> EstimateTable:
        """Columns of a list of estimates."""

        def col(name: str) -> npt.NDArray[np.float64]:
            return np.array([getattr(r, name) for r in rows], dtype=np.float64)

        return cls(
            t_us=np.array([r.t_us for r in rows], dtype=np.int64),
            phi_L=col("phi_L"),
            theta_L=col("theta_L"),
            phi_L_dot=col("phi_L_dot"),
            theta_L_dot=col("theta_L_dot"),
            u_L=col("u_L"),
            v_L=col("v_L"),
            detected=np.array([r.detected for r in rows], dtype=bool),
            valid=np.array([r.valid for r in rows], dtype=bool),
        )


def estimate_recording(
    events: EventArray,
    config: Config,
    attitude: AttitudeTrack | None = None,
    clock: StageClock | None = None,
    progress: Callable[[int], None] | None = None,
) -> EstimateTable:
    """Estimate at every update period over the whole recording."""
    estimator = CableEstimator(config)
    track = attitude if attitude is not None else AttitudeTrack.level()
    rows: list[CableEstimate] = []
    for t_now, batch in iter_updates(events, estimator.update_period_us):
        if clock is not None:
            clock.start()
        rows.append(estimator.update(batch, t_now, track, clock))
        if clock is not None:
            clock.stop()
        if progress is not None:
            progress(batch.shape[0])
    return EstimateTable.of(rows)
