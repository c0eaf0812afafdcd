"""Section IV-B, first half: the sliding window of events, voxel-grid downsampling, the polarity filter.

The window is kept incrementally. Each voxel holds integer sums (count, ON count, x, y, t offset) in
float64, which stay exact below 2^53, so an event leaving the window is subtracted without drift and a
voxel returns to exactly zero. Per update the work is proportional to the events that entered and left,
not to the whole window, which is what makes this faster than rebuilding the grid (see reference.py).

Voxels are aligned to absolute time bins of voxel_ms (not to the oldest event as PCL's VoxelGrid does),
so a voxel keeps its identity while the window slides. A bin is open at its start and closed at its end,
(b T, (b + 1) T], as the window and the updates are: with updates on a multiple of voxel_ms, each
update's events then fill one bin and the window holds whole bins. Closed at the start, 9 in 10 updates
spilled their events at exactly t_now (2-3 of 9000 outdoors) into a bin of their own, which cost a
plane of sums in and out of the window like a full one.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.events.types import EventArray

__all__ = ["VoxelCloud", "VoxelGridSpec", "VoxelWindow", "voxelize"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
U16Array = npt.NDArray[np.uint16]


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
    def plane(self) -> int:
        """Voxels in one time bin: the cells of the sensor."""
        return self.grid_u * self.grid_v

    def time_bin(self, t_us: IntArray) -> IntArray:
        """The time bin (b T, (b + 1) T] of each event time."""
        out: IntArray = (t_us - 1) // self.voxel_us
        return out

    def bin_start_us(self, time_bin: IntArray) -> IntArray:
        """The first microsecond of each time bin."""
        out: IntArray = time_bin * self.voxel_us + 1
        return out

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
    bins = spec.time_bin(t)
    gu = events["x"].astype(np.int64) // spec.voxel_u
    gv = events["y"].astype(np.int64) // spec.voxel_v
    key = (bins * spec.grid_u + gu) * spec.grid_v + gv
    cells, inverse = np.unique(key, return_inverse=True)
    cnt = np.bincount(inverse).astype(np.float64)
    mean = [np.bincount(inverse, weights=w.astype(np.float64)) / cnt for w in (events["x"], events["y"], t)]
    pos = np.bincount(inverse, weights=events["p"].astype(np.float64)) / cnt
    cell_t, rest = np.divmod(cells, spec.plane)
    cell_u, cell_v = np.divmod(rest, spec.grid_v)
    return VoxelCloud(mean[0], mean[1], mean[2], pos, cnt, cell_u, cell_v, cell_t)


class VoxelWindow:
    """The events of the last window_us as voxel sums, updated by what enters and what leaves.

    Each advance() becomes a chunk: its events' sums over the few time bins it spans, made by bincounts
    (one per sum and bin, no scatter), added to the grid as whole planes. With updates on a fixed period
    the window's edge falls on an earlier update's time, so a chunk leaves the window whole and leaving
    costs a plane subtraction instead of a pass over its events; only a chunk cut by the edge (irregular
    updates) is split event by event. Measured 10-20 % faster than scatter-adding every event in and out.
    """

    def __init__(self, spec: VoxelGridSpec) -> None:
        self.spec = spec
        self.plane = spec.plane
        self._sums = np.zeros((_SUMS, spec.slots * self.plane))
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
            # Usually every new event is inside the window; searching a structured field copies it first.
            old = int(events["t"][0]) <= oldest_kept
            first = int(np.searchsorted(events["t"], oldest_kept, side="right")) if old else 0
            columns = _on_sensor(events[first:], self.spec) if first < events.shape[0] else None
            if columns is not None:
                self._add(_Chunk(*columns, self.spec))
        self._expire(oldest_kept)

    def _add(self, chunk: _Chunk) -> None:
        self._chunks.append(chunk)
        bins = chunk.first_bin + np.arange(chunk.bins)
        self._slot_bin[bins % self.spec.slots] = bins
        self._apply(chunk, chunk.sums, 1.0)

    def _expire(self, oldest_kept: int) -> None:
        while self._chunks:
            chunk = self._chunks[0]
            if int(chunk.t[-1]) <= oldest_kept:
                self._apply(chunk, chunk.sums, -1.0)
                self._chunks.popleft()
                continue
            end = int(np.searchsorted(chunk.t, oldest_kept, side="right"))
            if end > chunk.start:
                gone = chunk.sums_of(chunk.start, end)
                chunk.sums -= gone
                self._apply(chunk, gone, -1.0)
                chunk.start = end
            break

    def _apply(self, chunk: _Chunk, sums: FloatArray, sign: float) -> None:
        """Add (sign 1) or subtract (-1) a chunk's per-bin planes of sums in the slots of their bins."""
        plane, slots = self.plane, self.spec.slots
        for b in range(chunk.bins):
            slot = (chunk.first_bin + b) % slots
            target = self._sums[:, slot * plane : (slot + 1) * plane]
            block = sums[:, b * plane : (b + 1) * plane]
            if sign > 0:
                target += block
            else:
                target -= block

    def mixed_voxels(self) -> VoxelCloud:
        """Centroids of the voxels holding both polarities (mean polarity strictly inside (0, 1))."""
        on, count = self._sums[_ON], self._sums[_COUNT]
        idx = np.flatnonzero((on > 0.0) & (on < count))
        return self._centroids(idx)

    def all_voxels(self) -> VoxelCloud:
        """Centroids of every occupied voxel (for inspection and plots)."""
        return self._centroids(np.flatnonzero(self._sums[_COUNT] > 0.0))

    def _centroids(self, idx: npt.NDArray[np.intp]) -> VoxelCloud:
        s = self._sums[:, idx]
        cnt = s[_COUNT]
        slot, rest = np.divmod(idx, self.plane)
        cell_u, cell_v = np.divmod(rest, self.spec.grid_v)
        cell_t = self._slot_bin[slot]
        t_us = self.spec.bin_start_us(cell_t) + s[_DT] / cnt
        return VoxelCloud(
            s[_X] / cnt, s[_Y] / cnt, t_us, s[_ON] / cnt, cnt, cell_u.astype(np.int64), cell_v.astype(np.int64), cell_t
        )


def _on_sensor(
    events: EventArray, spec: VoxelGridSpec
) -> tuple[IntArray, U16Array, U16Array, npt.NDArray[np.uint8]] | None:
    """The events' columns, contiguous and inside the sensor (None if none is).

    Structured fields are strided views: each column is copied once (the events may live in a ring
    that is overwritten before they leave the window). A file made for a larger sensor must not write
    into other voxels' cells.
    """
    t, x, y, p = events["t"].astype(np.int64), events["x"].copy(), events["y"].copy(), events["p"].copy()
    if int(x.max()) >= spec.width or int(y.max()) >= spec.height:
        inside = (x < spec.width) & (y < spec.height)
        t, x, y, p = t[inside], x[inside], y[inside], p[inside]
    return (t, x, y, p) if t.shape[0] else None


# Rows of the sums: event count, ON count, sums of x, y and of t minus the start of its time bin (kept
# small so float64 sums of integers stay exact: an event leaving the window takes back exactly what it added).
_COUNT, _ON, _X, _Y, _DT = range(5)
_SUMS = 5


class _Chunk:
    """Events of one advance() and the sums they still hold in the window (rows as _SUMS, one plane per
    time bin the chunk spans), until every one of them has left it."""

    __slots__ = ("bins", "bounds", "cell", "first_bin", "p", "plane", "start", "start_us", "sums", "t", "x", "y")

    def __init__(self, t: IntArray, x: U16Array, y: U16Array, p: npt.NDArray[np.uint8], spec: VoxelGridSpec) -> None:
        self.t, self.x, self.y, self.p = t, x, y, p
        self.plane = spec.plane
        # t is sorted, so the events of each time bin are a slice, found by bisection: no per-event
        # division, and each bin is summed into its own plane.
        first, last = (int(b) for b in spec.time_bin(t[[0, -1]]))
        self.first_bin, self.bins = first, last - first + 1
        self.start_us = spec.bin_start_us(first + np.arange(self.bins, dtype=np.int64))
        inner = np.searchsorted(t, self.start_us[1:], side="left")
        self.bounds = np.concatenate([[0], inner, [t.shape[0]]])
        # In the events' uint16 while the plane's cell numbers fit it: integer division of uint16 is
        # several times faster than of int64.
        column = x // spec.voxel_u
        if self.plane > 2**16:
            column = column.astype(np.intp)
        self.cell = (column * spec.grid_v + y // spec.voxel_v).astype(np.intp)
        self.start = 0
        self.sums = self.sums_of(0, t.shape[0])

    def sums_of(self, lo: int, hi: int) -> FloatArray:
        """The sums of events lo:hi, one plane per bin: a bincount per row and bin, no scatter."""
        plane = self.plane
        out = np.empty((_SUMS, self.bins * plane))  # every block is written below
        for b in range(self.bins):
            a, z = max(lo, int(self.bounds[b])), min(hi, int(self.bounds[b + 1]))
            cell, block = self.cell[a:z], out[:, b * plane : (b + 1) * plane]
            if a >= z:
                block.fill(0.0)
                continue
            block[_COUNT] = np.bincount(cell, minlength=plane)
            block[_ON] = np.bincount(cell, weights=self.p[a:z], minlength=plane)
            block[_X] = np.bincount(cell, weights=self.x[a:z], minlength=plane)
            block[_Y] = np.bincount(cell, weights=self.y[a:z], minlength=plane)
            block[_DT] = np.bincount(cell, weights=self.t[a:z] - self.start_us[b], minlength=plane)
        return out
