"""Accuracy against ground truth, per-stage timings, and the plot of the paper's Fig. 6."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cableflight.estimation.offline import EstimateTable

__all__ = ["TRUTH_HEADER", "Accuracy", "accuracy", "format_accuracy", "plot_estimates", "stage_timings"]

TRUTH_HEADER = ("t_s", "phi_L_rad", "theta_L_rad", "phi_L_dot_rad_s", "theta_L_dot_rad_s")
_QUANTITIES = ("phi_L", "theta_L", "phi_L_dot", "theta_L_dot")


@dataclass(frozen=True, slots=True)
class Accuracy:
    """RMSE of each angle (deg) and rate (deg/s) over valid estimates, and how often the cable was seen."""

    rmse_phi_L_deg: float
    rmse_theta_L_deg: float
    rmse_phi_L_dot_deg_s: float
    rmse_theta_L_dot_deg_s: float
    detection_rate: float
    valid_rate: float
    updates: int

    def as_dict(self) -> dict[str, Any]:
        """For the JSON report."""
        return asdict(self)


def truth_at(truth: dict[str, npt.NDArray[np.float64]], t_us: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
    """Truth interpolated to the estimate times, shape (k, 4)."""
    t_s = t_us / 1e6
    return np.column_stack([np.interp(t_s, truth["t_s"], truth[h]) for h in TRUTH_HEADER[1:]])


def accuracy(table: EstimateTable, truth: dict[str, npt.NDArray[np.float64]]) -> Accuracy:
    """Compare estimates with truth (inside the truth's time span)."""
    inside = (table.t_us / 1e6 >= truth["t_s"][0]) & (table.t_us / 1e6 <= truth["t_s"][-1])
    ok = table.valid & inside
    est = np.column_stack([getattr(table, q) for q in _QUANTITIES])[ok]
    err = est - truth_at(truth, table.t_us[ok])
    rmse = np.rad2deg(np.sqrt(np.mean(err**2, axis=0))) if err.size else np.full(4, np.nan)
    n = int(inside.sum())
    return Accuracy(
        rmse_phi_L_deg=float(rmse[0]),
        rmse_theta_L_deg=float(rmse[1]),
        rmse_phi_L_dot_deg_s=float(rmse[2]),
        rmse_theta_L_dot_deg_s=float(rmse[3]),
        detection_rate=float(table.detected[inside].mean()) if n else 0.0,
        valid_rate=float(ok.sum() / n) if n else 0.0,
        updates=n,
    )


def stage_timings(samples: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """Median and p99 (microseconds) of every stage and of the whole update ("total")."""
    return {
        k: {"median_us": float(np.median(v)), "p99_us": float(np.percentile(v, 99)), "count": len(v)}
        for k, v in samples.items()
        if v
    }


def format_accuracy(rows: list[tuple[str, Accuracy]]) -> str:
    """A plain text table, one row per run."""
    head = f"{'run':<18}{'phi_L':>8}{'theta_L':>9}{'phi_dot':>9}{'theta_dot':>10}{'detect':>8}"
    unit = f"{'':<18}{'deg':>8}{'deg':>9}{'deg/s':>9}{'deg/s':>10}{'%':>8}"
    lines = [head, unit]
    for name, a in rows:
        lines.append(
            f"{name:<18}{a.rmse_phi_L_deg:>8.2f}{a.rmse_theta_L_deg:>9.2f}{a.rmse_phi_L_dot_deg_s:>9.1f}"
            f"{a.rmse_theta_L_dot_deg_s:>10.1f}{100 * a.detection_rate:>8.1f}"
        )
    return "\n".join(lines)


def plot_estimates(table: EstimateTable, truth: dict[str, npt.NDArray[np.float64]] | None, path: Path) -> None:
    """Angles and rates against truth over time (the paper's Fig. 6, with the rates added)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = table.t_us / 1e6
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    labels = (r"$\phi_L$ [deg]", r"$\theta_L$ [deg]", r"$\dot\phi_L$ [deg/s]", r"$\dot\theta_L$ [deg/s]")
    for ax, q, label, h in zip(axes, _QUANTITIES, labels, TRUTH_HEADER[1:], strict=True):
        if truth is not None:
            ax.plot(truth["t_s"], np.rad2deg(truth[h]), color="black", lw=1.2, label="truth")
        ax.plot(t, np.rad2deg(getattr(table, q)), ".", color="tab:red", ms=2, label="event camera")
        missed = ~table.detected
        ax.plot(t[missed], np.rad2deg(getattr(table, q))[missed], "x", color="tab:orange", ms=3,
                label="not detected (Bezier only)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
