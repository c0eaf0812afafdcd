"""Section IV-B, first half: the sliding window of events, voxel-grid downsampling, the polarity filter.

The window is kept incrementally. Each voxel holds integer sums (count, ON count, x, y, t offset) in
float64, which stay exact below 2^53, so an event leaving the window is subtracted without drift and a
voxel returns to exactly zero. Per update the work is proportional to the events that entered and left,
not to the whole window, which is what makes this faster than rebuilding the grid (see reference.py).

Voxels are aligned to absolute time bins of voxel_ms (not to the oldest event as PCL's VoxelGrid does),
so a voxel keeps its identity while the window slides.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.events.types import EventArray

__all__ = ["VoxelCloud", "VoxelGridSpec", "VoxelWindow", "voxelize"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class VoxelGridSpec:
    """Voxel sizes n_u x n_v pixels x n_t microseconds over a sensor and a window of window_us."""

    width: int
    height: int
    voxel_u: int
    voxel_v: int
    voxel_us: int
    window_us: int

    @property
    def grid_u(self) -> int:
        """Voxels across the sensor."""
        return -(-self.width // self.voxel_u)

    @property
    def grid_v(self) -> int:
        """Voxels down the sensor."""
        return -(-self.height // self.voxel_v)

    @property
    def slots(self) -> int:
        """Time bins kept: every bin the window can touch, plus one being filled."""
        return math.ceil(self.window_us / self.voxel_us) + 2


@dataclass(frozen=True, slots=True)
class VoxelCloud:
    """Centroids of voxels: position (px), time (us, float), mean polarity, event count, voxel cell."""

    u: FloatArray
    v: FloatArray
    t_us: FloatArray
    polarity: FloatArray
    count: FloatArray
    cell_u: IntArray
    cell_v: IntArray
    cell_t: IntArray  # absolute time bin

    def __len__(self) -> int:
        return int(self.u.shape[0])

    def subset(self, index: npt.NDArray[np.intp] | npt.NDArray[np.bool_]) -> VoxelCloud:
        """The centroids selected by an index or mask."""
        return VoxelCloud(*(getattr(self, f)[index] for f in VoxelCloud.__slots__))


def voxelize(spec: VoxelGridSpec, events: EventArray) -> VoxelCloud:
    """Downsample events to voxel centroids from scratch (the reference path; PCL's VoxelGrid idea)."""
    t = events["t"].astype(np.int64)
    bins = t // spec.voxel_us
    gu = events["x"].astype(np.int64) // spec.voxel_u
    gv = events["y"].astype(np.int64) // spec.voxel_v
    key = (bins * spec.grid_u + gu) * spec.grid_v + gv
    cells, inverse = np.unique(key, return_inverse=True)
    cnt = np.bincount(inverse).astype(np.float64)
    mean = [np.bincount(inverse, weights=w.astype(np.float64)) / cnt for w in (events["x"], events["y"], t)]
    pos = np.bincount(inverse, weights=events["p"].astype(np.float64)) / cnt
    cell_t, rest = np.divmod(cells, spec.grid_u * spec.grid_v)
    cell_u, cell_v = np.divmod(rest, spec.grid_v)
    return VoxelCloud(mean[0], mean[1], mean[2], pos, cnt, cell_u, cell_v, cell_t)


class VoxelWindow:
    """The events of the last window_us as voxel sums, updated by what enters and what leaves."""

    def __init__(self, spec: VoxelGridSpec) -> None:
        self.spec = spec
        self._plane = spec.grid_u * spec.grid_v
        n = spec.slots * self._plane
        self._count = np.zeros(n)
        self._on = np.zeros(n)
        self._sum_x = np.zeros(n)
        self._sum_y = np.zeros(n)
        self._sum_dt = np.zeros(n)  # t minus the start of its time bin, so sums stay small and exact
        self._slot_bin = np.full(spec.slots, -1, dtype=np.int64)
        self._chunks: deque[_Chunk] = deque()
        self._t_now = -(2**62)

    def __len__(self) -> int:
        """Events currently in the window."""
        return sum(len(c.t) - c.start for c in self._chunks)

    def advance(self, events: EventArray, t_now_us: int) -> None:
        """Add events (t <= t_now_us, time-ordered) and drop those at or before t_now_us - window_us."""
        if t_now_us < self._t_now:
            raise ValueError(f"window cannot go back in time ({t_now_us} < {self._t_now})")
        self._t_now = t_now_us
        oldest_kept = t_now_us - self.spec.window_us
        if events.shape[0]:
            t = events["t"]
            first = int(np.searchsorted(t, oldest_kept, side="right"))
            if first < events.shape[0]:
                self._add(_Chunk(events[first:], self.spec))
        self._expire(oldest_kept)

    def _add(self, chunk: _Chunk) -> None:
        self._chunks.append(chunk)
        bins = chunk.bin
        self._slot_bin[bins % self.spec.slots] = bins
        self._scatter(chunk, 0, len(chunk.t), np.add.at)

    def _expire(self, oldest_kept: int) -> None:
        while self._chunks:
            chunk = self._chunks[0]
            end = int(np.searchsorted(chunk.t, oldest_kept, side="right"))
            if end > chunk.start:
                self._scatter(chunk, chunk.start, end, np.subtract.at)
                chunk.start = end
            if chunk.start < len(chunk.t):
                break
            self._chunks.popleft()

    def _scatter(self, chunk: _Chunk, lo: int, hi: int, scatter: Callable[..., None]) -> None:
        """Add (np.add.at) or remove (np.subtract.at) events lo:hi of a chunk in the voxel sums.

        Unbuffered scatter-adds straight into the grid: no full-grid temporary, as bincount makes, and
        no signed copies of the events (measured fastest).
        """
        cell = chunk.cell[lo:hi]
        scatter(self._count, cell, 1.0)
        scatter(self._on, cell, chunk.p[lo:hi])
        scatter(self._sum_x, cell, chunk.x[lo:hi])
        scatter(self._sum_y, cell, chunk.y[lo:hi])
        scatter(self._sum_dt, cell, chunk.dt[lo:hi])

    def mixed_voxels(self) -> VoxelCloud:
        """Centroids of the voxels holding both polarities (mean polarity strictly inside (0, 1))."""
        on, count = self._on, self._count
        idx = np.flatnonzero((on > 0.0) & (on < count))
        return self._centroids(idx)

    def all_voxels(self) -> VoxelCloud:
        """Centroids of every occupied voxel (for inspection and plots)."""
        return self._centroids(np.flatnonzero(self._count > 0.0))

    def _centroids(self, idx: npt.NDArray[np.intp]) -> VoxelCloud:
        cnt = self._count[idx]
        slot, rest = np.divmod(idx, self._plane)
        cell_u, cell_v = np.divmod(rest, self.spec.grid_v)
        cell_t = self._slot_bin[slot]
        t_us = cell_t * float(self.spec.voxel_us) + self._sum_dt[idx] / cnt
        return VoxelCloud(
            self._sum_x[idx] / cnt,
            self._sum_y[idx] / cnt,
            t_us,
            self._on[idx] / cnt,
            cnt,
            cell_u.astype(np.int64),
            cell_v.astype(np.int64),
            cell_t,
        )


class _Chunk:
    """Events of one advance() with their voxel cell, kept until every one of them has left the window."""

    __slots__ = ("bin", "cell", "dt", "p", "start", "t", "x", "y")

    def __init__(self, events: EventArray, spec: VoxelGridSpec) -> None:
        # Structured fields are strided views: copy each column once into a contiguous array.
        t = events["t"].astype(np.int64)
        self.t = t
        self.x = events["x"].astype(np.float64)
        self.y = events["y"].astype(np.float64)
        self.p = events["p"].astype(np.float64)
        # t is sorted, so the few time bins a chunk spans are found by bisection instead of dividing
        # every timestamp; the window spans fewer bins than there are slots, so a range is exact.
        first, last = int(t[0]) // spec.voxel_us, int(t[-1]) // spec.voxel_us
        self.bin = np.arange(first, last + 1, dtype=np.int64)
        starts = self.bin * spec.voxel_us
        bounds = np.searchsorted(t, starts[1:], side="left")
        per_bin = np.diff(np.concatenate([[0], bounds, [t.shape[0]]]))
        self.dt = (t - np.repeat(starts, per_bin)).astype(np.float64)
        slot_base = (self.bin % spec.slots) * (spec.grid_u * spec.grid_v)
        gu = events["x"] // spec.voxel_u
        gv = events["y"] // spec.voxel_v
        self.cell = np.repeat(slot_base, per_bin) + gu.astype(np.int64) * spec.grid_v + gv
        self.start = 0
