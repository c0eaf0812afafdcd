from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.estimation.clustering import ClusterMetric, GridClusterer, connected_labels
from cableflight.estimation.reference import KDTreeClusterer
from cableflight.estimation.voxels import VoxelCloud, VoxelGridSpec

SPEC = VoxelGridSpec(width=100, height=80, voxel_u=5, voxel_v=3, voxel_us=5000, window_us=25_000)


def _cloud(u: np.ndarray, v: np.ndarray, t_us: np.ndarray) -> VoxelCloud:
    n = u.shape[0]
    return VoxelCloud(
        u.astype(float),
        v.astype(float),
        t_us.astype(float),
        np.full(n, 0.5),
        np.full(n, 2.0),
        (u // SPEC.voxel_u).astype(np.int64),
        (v // SPEC.voxel_v).astype(np.int64),
        (t_us // SPEC.voxel_us).astype(np.int64),
    )


def _partition(labels: np.ndarray) -> set[frozenset[int]]:
    return {frozenset(np.flatnonzero(labels == k).tolist()) for k in np.unique(labels)}


def test_hand_made_clusters() -> None:
    # A vertical line of centroids 3 px apart (one cluster), a far pair, and a lone point.
    u = np.array([50, 50, 50, 50, 9, 12, 90])  # one centroid per voxel, as the window gives
    v = np.array([10, 13, 16, 19, 70, 70, 5])
    labels = GridClusterer(SPEC, ClusterMetric(4.0, 1.0)).labels(_cloud(u, v, np.full(7, 2000)))
    assert _partition(labels) == {frozenset({0, 1, 2, 3}), frozenset({4, 5}), frozenset({6})}


def test_time_separates_clusters_through_the_time_scale() -> None:
    u, v = np.array([50, 50]), np.array([10, 10])
    t = np.array([1000, 11_000])  # 10 ms apart
    assert len(set(GridClusterer(SPEC, ClusterMetric(6.0, 1.0)).labels(_cloud(u, v, t)))) == 2
    assert len(set(GridClusterer(SPEC, ClusterMetric(6.0, 0.5)).labels(_cloud(u, v, t)))) == 1


def test_connected_labels_of_a_long_chain_and_isolated_nodes() -> None:
    n = 500
    i = np.arange(0, n - 101, dtype=np.int64)
    labels = connected_labels(n, i[::-1], i[::-1] + 1)
    assert len(set(labels[: n - 100].tolist())) == 1
    assert len(set(labels.tolist())) == 1 + 100


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.integers(1, 300), st.floats(1.0, 12.0), st.floats(0.2, 2.0))
def test_grid_clustering_equals_kdtree_region_growing(seed: int, n: int, tol: float, scale: float) -> None:
    rng = np.random.default_rng(seed)
    # Unique cells, as the voxel window guarantees: one centroid per voxel.
    cells = rng.choice(SPEC.plane * 5, size=min(n, 500), replace=False)
    ct, rest = np.divmod(cells, SPEC.plane)
    cu, cv = np.divmod(rest, SPEC.grid_v)
    u = cu * SPEC.voxel_u + rng.uniform(0, SPEC.voxel_u - 1, cells.size)
    v = cv * SPEC.voxel_v + rng.uniform(0, SPEC.voxel_v - 1, cells.size)
    t = ct * SPEC.voxel_us + rng.uniform(0, SPEC.voxel_us - 1, cells.size)
    cloud = VoxelCloud(u, v, t, np.full(cells.size, 0.5), np.ones(cells.size), cu, cv, ct)
    metric = ClusterMetric(tol, scale)
    fast = GridClusterer(SPEC, metric).labels(cloud)
    ref = KDTreeClusterer(metric).labels(cloud)
    assert _partition(fast) == _partition(ref)
