"""The last N detections as (t_us, n_W) in preallocated arrays, always readable as one time-ordered view."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["DetectionHistory"]


class DetectionHistory:
    """A ring of capacity N kept in a buffer of 2N, so the newest N are always contiguous (no copies to
    read; one copy of N rows every N appends)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._t = np.zeros(2 * capacity, dtype=np.int64)
        self._n = np.zeros((2 * capacity, 3))
        self._q = np.zeros(2 * capacity)
        self._end = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    @property
    def newest_us(self) -> int | None:
        """Time of the newest detection."""
        return int(self._t[self._end - 1]) if self._size else None

    def append(self, t_us: int, n_W: npt.NDArray[np.float64], quality: float = 1.0) -> None:
        """Add the newest detection (the oldest falls out when full); quality in (0, 1] weighs it."""
        if self._end == self._t.shape[0]:
            keep = self.capacity - 1
            for buf in (self._t, self._n, self._q):
                buf[:keep] = buf[self._end - keep : self._end]
            self._end = keep
        self._t[self._end] = t_us
        self._n[self._end] = n_W
        self._q[self._end] = quality
        self._end += 1
        self._size = min(self._size + 1, self.capacity)

    def clear(self) -> None:
        """Forget every detection (they came from a track that was not the cable)."""
        self._end = self._size = 0

    def times_us(self) -> npt.NDArray[np.int64]:
        """Detection times, oldest first (a view)."""
        return self._t[self._end - self._size : self._end]

    def qualities(self) -> npt.NDArray[np.float64]:
        """Detection qualities, oldest first (a view)."""
        return self._q[self._end - self._size : self._end]

    def directions(self) -> npt.NDArray[np.float64]:
        """Cable directions in W, oldest first, shape (size, 3) (a view)."""
        return self._n[self._end - self._size : self._end]
