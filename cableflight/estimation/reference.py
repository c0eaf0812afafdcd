"""The paper-faithful reference: the same pipeline, recomputed from scratch for every window.

Every update re-voxelises all events of the window (PCL's VoxelGrid idea: sort by voxel, average),
clusters the mixed-polarity centroids with a KD-tree and region growing, as PCL's
EuclideanClusterExtraction does, and sets the Bezier QP up anew. It exists to check the incremental
window and the grid clustering (they must agree with it) and as the benchmark's baseline; it is not
used in flight.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from cableflight.config import Config
from cableflight.estimation.bezier import BezierFit, BezierSmoother
from cableflight.estimation.clustering import ClusterMetric
from cableflight.estimation.pipeline import CableEstimator
from cableflight.estimation.voxels import VoxelCloud, VoxelGridSpec, voxelize
from cableflight.events.types import EVENT_DTYPE, EventArray

__all__ = ["ColdBezier", "KDTreeClusterer", "RebuildWindow", "reference_estimator"]


class RebuildWindow:
    """Keeps the window's raw events and voxelises them from scratch when asked."""

    def __init__(self, spec: VoxelGridSpec) -> None:
        self.spec = spec
        self._chunks: deque[EventArray] = deque()
        self._t_now = -(2**62)

    def advance(self, events: EventArray, t_now_us: int) -> None:
        """Append the new events and forget those at or before t_now_us - window_us."""
        self._t_now = t_now_us
        if events.shape[0]:
            self._chunks.append(events)
        oldest_kept = t_now_us - self.spec.window_us
        while self._chunks:
            first = int(np.searchsorted(self._chunks[0]["t"], oldest_kept, side="right"))
            if first < self._chunks[0].shape[0]:
                self._chunks[0] = self._chunks[0][first:]
                break
            self._chunks.popleft()

    def events(self) -> EventArray:
        """The events in the window."""
        return np.concatenate(list(self._chunks)) if self._chunks else np.empty(0, dtype=EVENT_DTYPE)

    def all_voxels(self) -> VoxelCloud:
        """Every occupied voxel, from scratch."""
        return voxelize(self.spec, self.events())

    def mixed_voxels(self) -> VoxelCloud:
        """The voxels of both polarities, from scratch."""
        cloud = self.all_voxels()
        return cloud.subset((cloud.polarity > 0.0) & (cloud.polarity < 1.0))


class KDTreeClusterer:
    """Euclidean cluster extraction by region growing over KD-tree radius searches (PCL's algorithm)."""

    def __init__(self, metric: ClusterMetric) -> None:
        self.metric = metric

    def labels(self, cloud: VoxelCloud) -> npt.NDArray[np.int64]:
        """Cluster label of every centroid, clusters numbered in the order they were grown."""
        n = len(cloud)
        labels = np.full(n, -1, dtype=np.int64)
        if n == 0:
            return labels
        points = self.metric.points(cloud)
        tree = cKDTree(points)
        neighbours = tree.query_ball_point(points, self.metric.tolerance_px, workers=1)
        current = 0
        for seed in range(n):
            if labels[seed] >= 0:
                continue
            labels[seed] = current
            queue = [seed]
            while queue:
                for j in neighbours[queue.pop()]:
                    if labels[j] < 0:
                        labels[j] = current
                        queue.append(j)
            current += 1
        return labels


class ColdBezier(BezierSmoother):
    """The Bezier QP of Eq. 7-8 set up anew and solved by OSQP for every fit, as the paper solves it.

    No state is carried from the previous window, and there is no shortcut: BezierSmoother skips OSQP
    when the least-squares curve already meets Eq. 8 (then it is the QP's optimum), which is one of this
    project's speed-ups, not the paper's method.
    """

    def fit(
        self,
        t_us: npt.NDArray[np.int64],
        uv: npt.NDArray[np.float64],
        t_now_us: int,
        quality: npt.NDArray[np.float64] | None = None,
    ) -> BezierFit:
        """As BezierSmoother.fit, from a fresh OSQP problem."""
        self._solver = None
        self._warm = None
        return super().fit(t_us, uv, t_now_us, quality)

    def _unconstrained(
        self, H: npt.NDArray[np.float64], rhs: npt.NDArray[np.float64], bound: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64] | None:
        """Never: every fit goes to OSQP."""
        return None


def reference_estimator(config: Config) -> CableEstimator:
    """A CableEstimator rebuilt from scratch every window: voxels, KD-tree clusters, Bezier QP (the
    paper's point-cloud detector, whichever detector the config asks for)."""
    est = config.estimator
    estimator = CableEstimator(config.with_detector("rules"))
    estimator.bezier = ColdBezier(estimator.bezier.settings)
    estimator.window = RebuildWindow(estimator.spec)  # type: ignore[assignment]
    estimator.clusterer = KDTreeClusterer(  # type: ignore[assignment]
        ClusterMetric(est.cluster_tolerance_px, est.time_scale_px_per_ms)
    )
    return estimator
