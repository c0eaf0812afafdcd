"""One window of events as the u-v-t point cloud and its processing stages (the paper's Fig. 1 and Fig. 5):
raw events by polarity, voxel centroids, the mixed-polarity voxels that survive the filter, and the
largest Euclidean cluster among them (the cable's candidate).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cableflight.config import Config
from cableflight.estimation.clustering import ClusterMetric, GridClusterer
from cableflight.estimation.pipeline import grid_spec
from cableflight.estimation.voxels import voxelize
from cableflight.events.types import EventArray

__all__ = ["plot_window", "window_stages"]

MAX_PLOTTED = 20_000  # raw events drawn (sampled evenly): a scatter of more says nothing more


def window_stages(events: EventArray, t_end_us: int, config: Config) -> dict[str, np.ndarray]:
    """Each stage as (N, 4) arrays of u px, v px, t ms (relative to the window's end), colour value."""
    spec = grid_spec(config)
    window = events[(events["t"] > t_end_us - spec.window_us) & (events["t"] <= t_end_us)]
    t_ms = (window["t"].astype(np.float64) - t_end_us) / 1000.0
    raw = np.column_stack([window["x"], window["y"], t_ms, window["p"]]).astype(float)
    cloud = voxelize(spec, window)
    rel = (cloud.t_us - t_end_us) / 1000.0
    voxels = np.column_stack([cloud.u, cloud.v, rel, cloud.polarity])
    mixed_mask = (cloud.polarity > 0.0) & (cloud.polarity < 1.0)
    mixed = voxels[mixed_mask]
    cluster = np.empty((0, 4))
    if mixed_mask.any():
        est = config.estimator
        labels = GridClusterer(spec, ClusterMetric(est.cluster_tolerance_px, est.time_scale_px_per_ms)).labels(
            cloud.subset(mixed_mask))
        largest = np.bincount(labels).argmax()
        cluster = mixed[labels == largest]
    return {"events": raw, "voxels": voxels, "mixed-polarity voxels": mixed, "largest cluster": cluster}


def plot_window(stages: dict[str, np.ndarray], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 10))
    for k, (name, stage) in enumerate(stages.items(), start=1):
        ax = fig.add_subplot(2, 2, k, projection="3d")
        pts = stage[np.linspace(0, len(stage) - 1, MAX_PLOTTED).astype(int)] if len(stage) > MAX_PLOTTED else stage
        colours = np.where(pts[:, 3] > 0.5, "tab:purple", "tab:red") if name == "events" else "tab:blue"
        ax.scatter(pts[:, 0], pts[:, 2], pts[:, 1], s=1 if name == "events" else 4, c=colours, depthshade=False)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("t [ms]")
        ax.set_zlabel("v [px]")
        ax.invert_zaxis()  # image rows grow downwards
        ax.set_title(f"{name} ({len(stages[name]):,})")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
