"""What a recording holds: format, resolution, count, duration, mean and peak rate, polarity balance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cableflight.events.types import Recording

__all__ = ["RecordingSummary", "summarise"]

PEAK_BIN_US = 10_000  # the peak rate is over 10 ms bins: what the estimator's window sees


@dataclass(frozen=True, slots=True)
class RecordingSummary:
    format: str
    width: int | None
    height: int | None
    events: int
    duration_s: float
    mean_rate_ev_s: float
    peak_rate_ev_s: float
    on_fraction: float

    def lines(self) -> list[str]:
        size = f"{self.width}x{self.height}" if self.width and self.height else "not stated in the file"
        return [f"format       {self.format}", f"resolution   {size}", f"events       {self.events:,}",
                f"duration     {self.duration_s:.3f} s", f"mean rate    {self.mean_rate_ev_s / 1e6:.3f} Mev/s",
                f"peak rate    {self.peak_rate_ev_s / 1e6:.3f} Mev/s (over {PEAK_BIN_US // 1000} ms)",
                f"polarity     {100 * self.on_fraction:.1f} % ON, {100 * (1 - self.on_fraction):.1f} % OFF"]


def summarise(recording: Recording) -> RecordingSummary:
    ev = recording.events
    n = len(ev)
    duration_s = recording.duration_us / 1e6
    if n == 0:
        return RecordingSummary(recording.format, recording.width, recording.height, 0, 0.0, 0.0, 0.0, 0.0)
    t = ev["t"].astype(np.int64)
    counts = np.bincount((t - t[0]) // PEAK_BIN_US)
    return RecordingSummary(recording.format, recording.width, recording.height, n, duration_s,
                            n / duration_s if duration_s > 0 else 0.0, float(counts.max()) * 1e6 / PEAK_BIN_US,
                            float(np.count_nonzero(ev["p"])) / n)
