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
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from cableflight.estimation.voxels import VoxelCloud, VoxelGridSpec

__all__ = ["ClusterMetric", "cluster_points", "euclidean_clusters"]

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class ClusterMetric:
    """The space clusters are formed in: pixels, and milliseconds scaled to pixels."""

    tolerance_px: float
    time_scale_px_per_ms: float

    def points(self, cloud: VoxelCloud) -> npt.NDArray[np.float64]:
        """Centroids as (N, 3) points of that space."""
        return np.column_stack([cloud.u, cloud.v, cloud.t_us * (self.time_scale_px_per_ms / 1000.0)])


def cluster_points(points: npt.NDArray[np.float64], i: IntArray, j: IntArray, tolerance: float) -> IntArray:
    """Connected components of the candidate pairs (i, j) that lie within tolerance; labels per point."""
    n = points.shape[0]
    d2 = np.sum((points[i] - points[j]) ** 2, axis=1)
    keep = d2 <= tolerance * tolerance
    graph = coo_matrix((np.ones(int(keep.sum()), dtype=np.int8), (i[keep], j[keep])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64)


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
        self.offsets = offs[lin > 0]  # one of each +-pair, never the cell itself


class GridClusterer:
    """Euclidean clustering that finds neighbours through the voxel grid."""

    def __init__(self, spec: VoxelGridSpec, metric: ClusterMetric) -> None:
        self.spec = spec
        self.metric = metric
        self._near = _NeighbourOffsets(spec, metric)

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
        lookup = np.full(nb * nv * nu, -1, dtype=np.int64)
        lookup[lin] = np.arange(n)
        off = self._near.offsets
        off_lin = (off[:, 2] * nv + off[:, 1]) * nu + off[:, 0]
        neighbour = lookup[lin[:, None] + off_lin[None, :]]
        i, k = np.nonzero(neighbour >= 0)
        j = neighbour[i, k]
        return cluster_points(self.metric.points(cloud), i.astype(np.int64), j, self.metric.tolerance_px)


def euclidean_clusters(
    cloud: VoxelCloud, spec: VoxelGridSpec, metric: ClusterMetric
) -> IntArray:
    """Labels of the Euclidean clusters of a voxel cloud (one-shot convenience)."""
    return GridClusterer(spec, metric).labels(cloud)
