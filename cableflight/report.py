"""The flight report from a flight log: what was flown, how the cable swung, how fast the loop answered.

Works on any log the daemon wrote (a dry run has the simulator's true cable state in it as `truth`
records; a real flight has none, so its swing is the estimator's). Writes PNG plots and `summary.json`
with mission_completed, max_swing_deg, rmse_deg, latency_p50_ms and latency_p99_ms.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cableflight.errors import InputFileError
from cableflight.flightlog import read_flight_log

__all__ = ["FlightRecords", "load_records", "summarise", "write_report"]

FloatArray = npt.NDArray[np.float64]
FLYING_STATES = ("takeoff", "active", "hold", "returning", "landing")


@dataclass(frozen=True, slots=True)
class FlightRecords:
    by_kind: dict[str, list[dict[str, Any]]]
    skipped_lines: int
    files: list[Path]

    def kind(self, name: str) -> list[dict[str, Any]]:
        return self.by_kind.get(name, [])


def load_records(log: Path | Sequence[Path]) -> FlightRecords:
    """A log directory (every file in it), one log file or the files of one flight; InputFileError when
    there is nothing to read."""
    paths = [log] if isinstance(log, Path) else list(log)
    if not paths:
        raise InputFileError("no flight-log files to report on")
    for path in paths:
        if not path.exists():
            raise InputFileError(f"{path}: no such flight log (a directory of flight-*.jsonl or one such file)")
    contents = read_flight_log(log)
    if not contents.records:
        raise InputFileError(f"{', '.join(str(p) for p in paths)}: no flight-log records")
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for record in contents.records:
        by_kind.setdefault(str(record.get("kind")), []).append(record)
    return FlightRecords(by_kind, contents.skipped_lines, contents.files)


def _series(records: list[dict[str, Any]], *keys: str) -> FloatArray:
    rows = [[_num(r.get(k)) for k in keys] for r in records]
    return np.array(rows, dtype=float).reshape(-1, len(keys))


def _num(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def _estimates(rec: FlightRecords) -> FloatArray:
    """(t_s, phi, theta, phi_dot, theta_dot) of the valid estimates, t on the events' clock."""
    est = [r for r in rec.kind("estimate") if r.get("valid")]
    out = _series(est, "t_us", "phi", "theta", "phi_dot", "theta_dot")
    out[:, 0] /= 1e6
    return out


def _truth(rec: FlightRecords) -> FloatArray:
    rows = [r["truth"] for r in rec.kind("truth") if isinstance(r.get("truth"), list)]
    return np.array(rows, dtype=float).reshape(-1, 5)


def _flying_windows(rec: FlightRecords) -> list[tuple[float, float]]:
    """Autopilot-time intervals in a flying state (from the telemetry records)."""
    tel = rec.kind("telemetry")
    windows: list[tuple[float, float]] = []
    start = None
    for r in tel:
        t, flying = _num(r.get("boot_s")), r.get("state") in FLYING_STATES and r.get("armed")
        if flying and start is None and math.isfinite(t):
            start = t
        elif not flying and start is not None:
            windows.append((start, t))
            start = None
    if start is not None and tel:
        windows.append((start, _num(tel[-1].get("boot_s"))))
    return windows


def _inside(t: FloatArray, windows: list[tuple[float, float]]) -> npt.NDArray[np.bool_]:
    mask = np.zeros(len(t), dtype=bool)
    for a, b in windows:
        mask |= (t >= a) & (t <= b)
    return mask


def summarise(rec: FlightRecords) -> dict[str, Any]:
    transitions = rec.kind("transition")
    completed = any(t.get("reason") == "mission complete" for t in transitions) and any(
        t.get("to") == "done" for t in transitions)
    windows = _flying_windows(rec)
    est, truth = _estimates(rec), _truth(rec)
    swing_source = truth if len(truth) else est
    in_air = _inside(swing_source[:, 0], windows) if len(swing_source) else np.zeros(0, dtype=bool)
    max_swing = float(np.degrees(np.max(np.hypot(swing_source[in_air, 1], swing_source[in_air, 2])))) \
        if np.any(in_air) else None
    rmse = _rmse_deg(est, truth, windows)
    e2e = np.array([r["e2e_ms"] for r in rec.kind("sent") if isinstance(r.get("e2e_ms"), int | float)], dtype=float)
    return {
        "mission_completed": completed,
        "final_state": transitions[-1]["to"] if transitions else "idle",
        "max_swing_deg": None if max_swing is None else round(max_swing, 2),
        "max_swing_from": "truth" if len(truth) else "estimate",
        "rmse_deg": rmse,
        "latency_p50_ms": round(float(np.percentile(e2e, 50)), 2) if len(e2e) else None,
        "latency_p99_ms": round(float(np.percentile(e2e, 99)), 2) if len(e2e) else None,
        "targets_sent": len(rec.kind("sent")),
        "waypoints_reached": len(rec.kind("waypoint")),
        "transitions": [f"{t.get('frm')}->{t.get('to')}: {t.get('reason')}" for t in transitions],
        "skipped_log_lines": rec.skipped_lines,
    }


def _rmse_deg(est: FloatArray, truth: FloatArray, windows: list[tuple[float, float]]) -> dict[str, float] | None:
    """Estimate against the truth interpolated at the estimates' times, in the air only."""
    if len(est) == 0 or len(truth) < 2:
        return None
    order = np.argsort(truth[:, 0])
    truth = truth[order]
    t = est[:, 0]
    keep = _inside(t, windows) & (t >= truth[0, 0]) & (t <= truth[-1, 0])
    if not np.any(keep):
        return None
    errors = {name: est[keep, i] - np.interp(t[keep], truth[:, 0], truth[:, i]) for i, name in
              ((1, "phi_L"), (2, "theta_L"))}
    return {k: round(float(np.degrees(np.sqrt(np.mean(v**2)))), 3) for k, v in errors.items()}


def write_report(log: Path | Sequence[Path], out: Path, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Plots and summary.json from the flight log's records; `extra`: what the caller knows beside them
    (the dry run: what each of its processes cost), added to the summary."""
    rec = load_records(log)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(rec) | (extra or {})
    _plots(rec, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _plots(rec: FlightRecords, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tel = rec.kind("telemetry")
    pos = np.array([r["position"] for r in tel if isinstance(r.get("position"), list)], dtype=float).reshape(-1, 3)
    targets = np.array([r["target"] for r in rec.kind("command") if isinstance(r.get("target"), list)],
                       dtype=float).reshape(-1, 3)
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(pos[:, 0], pos[:, 1], label="vehicle")
    if len(targets):
        ax.plot(*np.unique(targets, axis=0)[:, :2].T, "rx", ms=10, label="waypoints")
    ax.set(xlabel="east (m)", ylabel="north (m)", title="trajectory", aspect="equal")
    ax.legend()
    fig.savefig(out / "trajectory.png", dpi=110)
    plt.close(fig)

    est, truth = _estimates(rec), _truth(rec)
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("phi_L (deg)", "theta_L (deg)", "phi_L rate (deg/s)",
                                              "theta_L rate (deg/s)"), strict=True)):
        if len(truth):
            ax.plot(truth[:, 0], np.degrees(truth[:, i + 1]), "k-", lw=1, label="truth")
        if len(est):
            ax.plot(est[:, 0], np.degrees(est[:, i + 1]), "-", lw=0.8, label="estimate")
        ax.set_ylabel(name)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("autopilot time (s)")
    fig.savefig(out / "cable.png", dpi=110)
    plt.close(fig)

    cmd = rec.kind("command")
    u = np.array([r["u"] for r in cmd if isinstance(r.get("u"), list)], dtype=float).reshape(-1, 4)
    t_cmd = np.array([r["t_s"] for r in cmd if isinstance(r.get("u"), list)], dtype=float)
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    for ax, col, name in zip(axes, u.T, ("roll (deg)", "pitch (deg)", "yaw (deg)", "climb (m/s)"), strict=True):
        ax.plot(t_cmd, col if name.startswith("climb") else np.degrees(col), lw=0.8)
        ax.set_ylabel(name)
    axes[-1].set_xlabel("daemon time (s)")
    fig.savefig(out / "commands.png", dpi=110)
    plt.close(fig)

    e2e = [r["e2e_ms"] for r in rec.kind("sent") if isinstance(r.get("e2e_ms"), int | float)]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.hist(e2e, bins=60)
    ax.set(xlabel="newest event -> SET_ATTITUDE_TARGET (ms)", ylabel="targets", title="end-to-end latency")
    fig.savefig(out / "latency.png", dpi=110)
    plt.close(fig)

    states = [(r["t_s"], r["to"]) for r in rec.kind("transition")]
    fig, ax = plt.subplots(figsize=(10, 3))
    names = sorted({s for _, s in states})
    if states:
        ax.step([t for t, _ in states], [names.index(s) for _, s in states], where="post")
    ax.set_yticks(range(len(names)), names)
    ax.set(xlabel="daemon time (s)", title="flight states")
    fig.tight_layout()
    fig.savefig(out / "states.png", dpi=110)
    plt.close(fig)
