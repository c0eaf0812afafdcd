"""Section IV-B: Euclidean clustering of the mixed-polarity centroids in (u, v, t).

Two centroids are linked when their distance in (u px, v px, t ms * time_scale) is at most the tolerance;
clusters are the connected components of that graph (what PCL's EuclideanClusterExtraction computes).
Here the neighbours are not searched in a KD-tree: every centroid sits in a known voxel cell, so only the
cells within reach of the tolerance can hold a neighbour, and all of them are looked up at once in a dense
grid. reference.py keeps the KD-tree search, and the tests check the two agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from cableflight.estimation.voxels import VoxelCloud, VoxelGridSpec

__all__ = ["ClusterMetric", "GridClusterer", "connected_labels"]

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class ClusterMetric:
    """The space clusters are formed in: pixels, and milliseconds scaled to pixels."""

    tolerance_px: float
    time_scale_px_per_ms: float

    def points(self, cloud: VoxelCloud) -> npt.NDArray[np.float64]:
        """Centroids as (N, 3) points of that space, column-major so each axis is contiguous."""
        return np.asfortranarray(np.column_stack([cloud.u, cloud.v, cloud.t_us * (self.time_scale_px_per_ms / 1000.0)]))


def connected_labels(n: int, i: IntArray, j: IntArray) -> IntArray:
    """Connected components of an undirected graph on n nodes with edges (i, j); a node's label is the
    index of its component's root (labels are not consecutive; bincount them for sizes).

    Vectorised union-find: hook every edge's larger root onto its smaller one, then halve paths by
    pointer jumping, until no edge joins two roots. A handful of rounds even for a long chain (the
    cable), and no sparse-matrix set-up, which costs more than the search at these sizes.
    """
    parent = np.arange(n, dtype=np.int64)
    ri, rj = i, j  # every node is its own root before the first round
    while i.size:
        np.minimum.at(parent, np.maximum(ri, rj), np.minimum(ri, rj))
        while True:
            # Two jumps a check: a chain halves twice, and the check costs as much as a jump.
            jumped = parent[parent]
            jumped = jumped[jumped]
            if (jumped == parent).all():
                break
            parent = jumped
        ri, rj = parent[i], parent[j]
        differ = ri != rj
        if not differ.any():
            break
        i, j, ri, rj = i[differ], j[differ], ri[differ], rj[differ]
    return parent


class _NeighbourOffsets:
    """Forward cell offsets (half the neighbourhood) that can hold a centroid within the tolerance."""

    def __init__(self, spec: VoxelGridSpec, metric: ClusterMetric) -> None:
        tol = metric.tolerance_px
        t_size = spec.voxel_us / 1000.0 * metric.time_scale_px_per_ms
        # Cells k apart along an axis hold centroids at least (k - 1) * size apart.
        self.reach = tuple(math.floor(tol / s) + 1 for s in (spec.voxel_u, spec.voxel_v, t_size))
        ru, rv, rt = self.reach
        du, dv, dt = np.meshgrid(
            np.arange(-ru, ru + 1), np.arange(-rv, rv + 1), np.arange(-rt, rt + 1), indexing="ij"
        )
        offs = np.column_stack([du.ravel(), dv.ravel(), dt.ravel()])
        lin = (offs[:, 2] * (2 * rv + 1) + offs[:, 1]) * (2 * ru + 1) + offs[:, 0]
        # The closest two centroids k cells apart can be: pixel means lie within [0, size - 1] of their
        # cell's corner, times within the bin. Offsets that cannot reach within tol are never looked at.
        k = np.abs(offs)
        gap_px = np.where(k[:, :2] > 0, (k[:, :2] - 1) * np.array([spec.voxel_u, spec.voxel_v]) + 1, 0)
        gap_t = np.maximum(k[:, 2] - 1, 0) * t_size
        reachable = gap_px[:, 0] ** 2 + gap_px[:, 1] ** 2 + gap_t**2 <= tol * tol
        self.offsets = offs[(lin > 0) & reachable]  # one of each +-pair, never the cell itself


class GridClusterer:
    """Euclidean clustering that finds neighbours through the voxel grid."""

    def __init__(self, spec: VoxelGridSpec, metric: ClusterMetric) -> None:
        self.spec = spec
        self.metric = metric
        self._near = _NeighbourOffsets(spec, metric)
        nb, nv, nu = self._lookup_shape
        # int32 (a window never holds 2^31 centroids): every update reads most of this grid, and at half the
        # bytes more of it is still in cache after the other stages (clustering 150 -> 145 us per update).
        self._lookup = np.full(nb * nv * nu, -1, dtype=np.int32)
        off = self._near.offsets
        self._offset_lin = (off[:, 2] * nv + off[:, 1]) * nu + off[:, 0]

    @cached_property
    def _lookup_shape(self) -> tuple[int, int, int]:
        ru, rv, rt = self._near.reach
        bins = self.spec.slots + 2 * rt
        return bins, self.spec.grid_v + 2 * rv, self.spec.grid_u + 2 * ru

    def labels(self, cloud: VoxelCloud) -> IntArray:
        """Cluster label of every centroid."""
        n = len(cloud)
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        ru, rv, rt = self._near.reach
        nb, nv, nu = self._lookup_shape
        bt = cloud.cell_t - int(cloud.cell_t.min()) + rt
        if int(bt.max()) >= nb - rt:
            raise ValueError("centroids span more time bins than the window holds")
        # A padded dense grid: neighbour lookups never leave it, so no bounds checks are needed.
        lin = (bt * nv + (cloud.cell_v + rv)) * nu + (cloud.cell_u + ru)
        lookup = self._lookup
        lookup[lin] = np.arange(n, dtype=np.int32)
        neighbour = lookup[lin[:, None] + self._offset_lin[None, :]].ravel()
        lookup[lin] = -1  # leave the grid empty for the next call: cheaper than refilling it
        pair = np.flatnonzero(neighbour >= 0)
        i, j = pair // self._offset_lin.shape[0], neighbour[pair].astype(np.intp)
        t_px = cloud.t_us * (self.metric.time_scale_px_per_ms / 1000.0)
        d2 = (cloud.u[i] - cloud.u[j]) ** 2 + (cloud.v[i] - cloud.v[j]) ** 2 + (t_px[i] - t_px[j]) ** 2
        keep = d2 <= self.metric.tolerance_px**2
        return connected_labels(n, i[keep], j[keep])
