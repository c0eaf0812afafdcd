"""The camera's clock against the host's: offset and drift, so events line up with autopilot telemetry.

Each USB transfer gives a pair (camera time of its newest event, host time it arrived). Arrival is late by
a variable USB and scheduling latency, never early, so the truth runs along the lower edge of the pairs.
Per bin of `bin_s` the earliest-arriving pair (the least latency) is kept; a least-squares line through
the kept pairs of the last `window_s` gives host = offset + (1 + drift) * camera. A crystal's drift is tens
of ppm: 50 ppm is 3 ms a minute, which is why a fixed offset will not do.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CameraClock"]


@dataclass
class CameraClock:
    bin_s: float = 0.5
    window_s: float = 60.0
    _bins: deque[tuple[int, float, float]] = field(default_factory=deque)  # (bin, camera_s, host - camera)
    _fit: tuple[float, float, float] | None = None  # (camera_ref_s, offset_s, drift)

    def observe(self, camera_us: int, host_s: float) -> None:
        """One transfer: the newest event's camera time and the host time the transfer arrived."""
        cam_s = camera_us / 1e6
        lag = host_s - cam_s
        b = int(cam_s // self.bin_s)
        if self._bins and self._bins[-1][0] == b:
            if lag < self._bins[-1][2]:
                self._bins[-1] = (b, cam_s, lag)
        else:
            if self._bins and b < self._bins[-1][0]:  # the camera's timestamps were reset: start over
                self._bins.clear()
            self._bins.append((b, cam_s, lag))
        while self._bins and self._bins[0][1] < cam_s - self.window_s:
            self._bins.popleft()
        self._fit = None

    def to_host(self, camera_us: int | np.ndarray) -> float | np.ndarray:
        """Host time (s) of camera time(s), in microseconds."""
        ref, offset, drift = self._solve()
        cam_s = np.asarray(camera_us, dtype=float) / 1e6
        out = cam_s + offset + drift * (cam_s - ref)
        return float(out) if out.ndim == 0 else out

    @property
    def drift_ppm(self) -> float:
        return self._solve()[2] * 1e6

    @property
    def ready(self) -> bool:
        return len(self._bins) >= 1

    def _solve(self) -> tuple[float, float, float]:
        if self._fit is not None:
            return self._fit
        if not self._bins:
            raise ValueError("camera clock: no observation yet")
        cam = np.array([b[1] for b in self._bins])
        lag = np.array([b[2] for b in self._bins])
        ref = float(cam.mean())
        if len(cam) < 3 or np.ptp(cam) < 2 * self.bin_s:
            self._fit = (ref, float(lag.min()), 0.0)
            return self._fit
        drift, offset = np.polyfit(cam - ref, lag, 1)
        # The line through the minima still sits above the lowest ones by their scatter: lower it onto them.
        offset += float(np.min(lag - (offset + drift * (cam - ref))))
        self._fit = (ref, float(offset), float(drift))
        return self._fit
