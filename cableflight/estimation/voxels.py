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
from typing import Literal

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
    (one per sum and bin, no scatter) straight into the planes of those bins. With updates on a fixed
    period the window's edge falls on an earlier update's time, so a chunk leaves the window whole, and
    a bin no other chunk holds events in is then simply zeroed: no chunk keeps its sums, and leaving
    costs no pass over its events. Only a bin shared by two chunks (irregular updates) or cut by the
    edge has the leaving events' sums recomputed and subtracted. Measured 10-20 % faster than
    scatter-adding every event in and out; zeroing instead of subtracting kept sums, a further 10 %.
    """

    def __init__(self, spec: VoxelGridSpec) -> None:
        self.spec = spec
        self.plane = spec.plane
        self._sums = np.zeros((_SUMS, spec.slots * self.plane))
        self._slot_bin = np.full(spec.slots, -1, dtype=np.int64)
        # Chunks holding events in each slot's bin: the last one to leave zeroes the plane.
        self._holders = [0] * spec.slots
        # Per slot, the flat indices of its mixed voxels until its sums change: with updates on a multiple
        # of voxel_ms only the bin being filled and the one leaving change, so an update scans those two
        # planes, not every slot's.
        self._slot_mixed: list[npt.NDArray[np.intp] | None] = [None] * spec.slots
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

    def _plane_of(self, slot: int) -> FloatArray:
        self._slot_mixed[slot] = None  # about to change
        plane: FloatArray = self._sums[:, slot * self.plane : (slot + 1) * self.plane]
        return plane

    def _add(self, chunk: _Chunk) -> None:
        self._chunks.append(chunk)
        for b in range(chunk.bins):
            if chunk.bounds[b] == chunk.bounds[b + 1]:
                continue  # no event in this bin: the chunk holds nothing there
            slot = (chunk.first_bin + b) % self.spec.slots
            self._slot_bin[slot] = chunk.first_bin + b
            chunk.sums_into(self._plane_of(slot), b, 0, len(chunk.t), "add" if self._holders[slot] else "over")
            self._holders[slot] += 1

    def _expire(self, oldest_kept: int) -> None:
        while self._chunks:
            chunk = self._chunks[0]
            whole = int(chunk.t[-1]) <= oldest_kept
            end = len(chunk.t) if whole else int(np.searchsorted(chunk.t, oldest_kept, side="right"))
            if end > chunk.start:
                self._take_back(chunk, end)
            if not whole:
                break
            self._chunks.popleft()

    def _take_back(self, chunk: _Chunk, end: int) -> None:
        """Remove the chunk's events start:end from the planes of their bins."""
        for b in range(chunk.bins):
            lo, hi = max(chunk.start, int(chunk.bounds[b])), min(end, int(chunk.bounds[b + 1]))
            if lo >= hi:
                continue
            slot = (chunk.first_bin + b) % self.spec.slots
            plane = self._plane_of(slot)
            last_in_bin = hi == int(chunk.bounds[b + 1])
            if last_in_bin and self._holders[slot] == 1:
                plane.fill(0.0)  # what is left there is exactly these events' sums
            else:
                chunk.sums_into(plane, b, lo, hi, "subtract")
            if last_in_bin:
                self._holders[slot] -= 1
        chunk.start = end

    def mixed_voxels(self) -> VoxelCloud:
        """Centroids of the voxels holding both polarities (mean polarity strictly inside (0, 1))."""
        return self._centroids(np.concatenate([self._mixed_in(slot) for slot in range(self.spec.slots)]))

    def _mixed_in(self, slot: int) -> npt.NDArray[np.intp]:
        found = self._slot_mixed[slot]
        if found is None:
            lo, hi = slot * self.plane, (slot + 1) * self.plane
            on, count = self._sums[_ON, lo:hi], self._sums[_COUNT, lo:hi]
            found = np.flatnonzero((on > 0.0) & (on < count)) + lo
            self._slot_mixed[slot] = found
        return found

    def all_voxels(self) -> VoxelCloud:
        """Centroids of every occupied voxel (for inspection and plots)."""
        return self._centroids(np.flatnonzero(self._sums[_COUNT] > 0.0))

    def _centroids(self, idx: npt.NDArray[np.intp]) -> VoxelCloud:
        s = self._sums[:, idx]
        cnt = s[_COUNT]
        means = s[_ON : _DT + 1] / cnt  # ON fraction, x, y, t offset: one division for the four rows
        slot, rest = np.divmod(idx, self.plane)
        cell_u, cell_v = np.divmod(rest, self.spec.grid_v)
        cell_t = self._slot_bin[slot]
        t_us = self.spec.bin_start_us(cell_t) + means[_DT - 1]
        return VoxelCloud(
            means[_X - 1], means[_Y - 1], t_us, means[_ON - 1], cnt,
            cell_u.astype(np.int64, copy=False), cell_v.astype(np.int64, copy=False), cell_t,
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
SumInto = Literal["over", "add", "subtract"]


class _Chunk:
    """Events of one advance() while any of them is still in the window, with their voxel cells and the
    slice of each time bin they span."""

    __slots__ = ("bins", "bounds", "cell", "first_bin", "p", "plane", "start", "start_us", "t", "x", "y")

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

    def sums_into(self, plane: FloatArray, b: int, lo: int, hi: int, how: SumInto) -> None:
        """Events lo:hi of bin b summed into a plane: written over it, added to it or subtracted from it.

        A bincount per row, no scatter. Writing over a plane no other chunk holds events in saves
        reading it back.
        """
        a, z = max(lo, int(self.bounds[b])), min(hi, int(self.bounds[b + 1]))
        cell, n = self.cell[a:z], self.plane
        rows = (
            (_COUNT, np.bincount(cell, minlength=n)),
            (_ON, np.bincount(cell, weights=self.p[a:z], minlength=n)),
            (_X, np.bincount(cell, weights=self.x[a:z], minlength=n)),
            (_Y, np.bincount(cell, weights=self.y[a:z], minlength=n)),
            (_DT, np.bincount(cell, weights=self.t[a:z] - self.start_us[b], minlength=n)),
        )
        for row, sums in rows:
            if how == "over":
                plane[row] = sums
            elif how == "add":
                plane[row] += sums
            else:
                plane[row] -= sums
