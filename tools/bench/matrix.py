"""The scene matrix: every kind of ground under the camera, at three heights and three ways of flying,
the indoor rig, and flights with no cable in view, each scored with each detector on the same recordings.

Cells are named `GROUND-HEIGHTm-MOTION` (plain, blobs, fine, lines, grass, gravel x 3, 6, 12 m x hover,
cruise, aggressive; outdoors under a sun drawn from the seed), `indoor`, and `nocable-GROUND` (the 8 m
cruise, nothing hanging). Targets (issue 27): up to
3 Mev/s each angle <= 2.0 deg RMSE and detection >= 97 %; 3-5 Mev/s <= 3.0 deg and >= 95 %; indoor
<= 1.0 deg and >= 99 %; no cable: under 1 % of updates detected. Detection is counted over the updates in
which the true load lay inside the image (load_in_view).
"""

from __future__ import annotations

import fnmatch
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import numpy.typing as npt
from record import ROOT, append_section

from cableflight.commands import run_estimate
from cableflight.commands.estimate import read_attitude
from cableflight.config import load_config
from cableflight.estimation.camera import CableGeometry
from cableflight.estimation.projection import EndProjection
from cableflight.estimation.report import Accuracy, truth_at
from cableflight.frames import cable_vector
from cableflight.sim.recording import write_recording
from cableflight.sim.scenes import GROUNDS, MOTIONS, OutdoorVariant, SceneSpec, make_scene, simulate

HEIGHTS_M = (3, 6, 12)
CELLS: tuple[str, ...] = (
    *(f"{g}-{h}m-{m}" for g in GROUNDS for h in HEIGHTS_M for m in MOTIONS),
    "indoor",
    "nocable-fine",
    "nocable-blobs",
    "nocable-grass",
)
# Bumped whenever the simulator renders a seed differently (2: the sun and its shadows, photographed
# ground, the line shortened below 4.8 m), so a cache never serves a scene the code no longer makes.
SIMULATOR_VERSION = 2


def scene_of(cell: str, seed: int) -> SceneSpec:
    """The scene a cell names, drawn from a seed."""
    if cell == "indoor":
        return make_scene("indoor", seed)
    if cell.startswith("nocable-"):
        return make_scene("outdoor", seed, OutdoorVariant(cell.removeprefix("nocable-"), 8.0, False))  # type: ignore[arg-type]
    ground, height, motion = cell.split("-")
    return make_scene("outdoor", seed, OutdoorVariant(ground, float(height.removesuffix("m")), True, motion))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class CellScore:
    """One cell, one detector: the mean over its seeds."""

    cell: str
    detector: str
    phi_deg: float
    theta_deg: float
    phi_dot_deg_s: float
    theta_dot_deg_s: float
    detected: float  # over the updates the load was in view (with no cable: over all)
    events_per_s: float
    seeds: int
    in_view: float  # the share of updates the load was in view

    def meets_target(self) -> bool:
        """Whether the cell is within issue 27's target for its kind."""
        if self.cell.startswith("nocable"):
            return self.detected < 0.01
        if self.cell == "indoor":
            return max(self.phi_deg, self.theta_deg) <= 1.0 and self.detected >= 0.99
        if self.events_per_s <= 3e6:
            return max(self.phi_deg, self.theta_deg) <= 2.0 and self.detected >= 0.97
        return max(self.phi_deg, self.theta_deg) <= 3.0 and self.detected >= 0.95


def cached_recording(label: str, seed: int, duration_s: float, root: Path,
                     spec_of: Callable[[int], SceneSpec]) -> Path:
    """The directory under root holding scene `label` at `seed`, simulated and written there unless there
    already. config.toml is written last, so a directory an interrupted run left without it is redone."""
    out = root / f"{label}-seed{seed}-{duration_s:g}s-v{SIMULATOR_VERSION}"
    if not (out / "config.toml").exists():
        write_recording(simulate(spec_of(seed), duration_s, seed), out)
    return out


@dataclass(frozen=True, slots=True)
class RecordingScore:
    """One recording's accuracy, its event rate, and the detection counted where the load was in view."""

    accuracy: Accuracy
    events_per_s: float
    in_view: float  # the share of updates in which the true load end lay inside the image
    detected_in_view: float  # the share of those in which the estimator found it (NaN: never in view)


def score_recording(out: Path, detector: str | None = None) -> RecordingScore:
    """Accuracy of the estimate of one recording, read as `cableflight estimate` reads it (with the
    detector given, else the recording's), its event rate, and its detection where the load was in view."""
    run = run_estimate(out / "events.npz", out / "config.toml", out / "attitude.csv", out / "truth.csv", detector)
    if run.accuracy is None or run.truth is None:
        raise SystemExit(f"{out}: no truth to score against")
    t = run.recording.events["t"]
    rate = t.shape[0] / max(float(t[-1] - t[0]) / 1e6, 1e-9) if t.shape[0] else 0.0
    seen = load_in_view(out, run.table.t_us, run.truth)
    detected = float(run.table.detected[seen].mean()) if seen.any() else float("nan")
    return RecordingScore(run.accuracy, rate, float(seen.mean()), detected)


def load_in_view(out: Path, t_us: npt.NDArray[np.int64], truth: dict[str, npt.NDArray[np.float64]]
                 ) -> npt.NDArray[np.bool_]:
    """Per update, whether the true end of the cable lay inside the image (edge_margin_px in). In an
    aggressive flight the load swings out of the lens's view for half a second at a time (gravel and
    grass at 6 m, seed 101: a fifth of the flight); no detector can find it there, and finding it there
    would be a phantom, so detection is scored over the updates it was in view."""
    config = load_config(out / "config.toml")
    if not config.cable.length_m > 0:
        return np.zeros(t_us.shape, dtype=bool)
    projection = EndProjection(CableGeometry.from_config(config, config.cable.length_m))
    attitude = read_attitude(out / "attitude.csv")
    state = truth_at(truth, t_us)
    margin, cam = config.estimator.edge_margin_px, config.camera
    seen = np.zeros(t_us.shape, dtype=bool)
    for k, (t, row) in enumerate(zip(t_us.tolist(), state, strict=True)):
        R_WB = attitude.rotation(t) if attitude is not None else np.eye(3)
        uv = projection.distorted(cable_vector(float(row[0]), float(row[1])), R_WB)
        seen[k] = (uv is not None and margin <= uv[0] <= cam.width - 1 - margin
                   and margin <= uv[1] <= cam.height - 1 - margin)
    return seen


def _mean(values: list[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def score_cell(cell: str, seeds: list[int], detector: str, duration_s: float, root: Path) -> CellScore:
    """A cell's mean scores over its seeds (RMSE over valid estimates; NaN where there were none)."""
    scores = [score_recording(cached_recording(cell, seed, duration_s, root, partial(scene_of, cell)), detector)
              for seed in seeds]
    acc = [r.accuracy for r in scores]
    # With no cable in view every detection is a phantom: counted over the whole flight.
    nocable = cell.startswith("nocable")
    return CellScore(
        cell, detector, _mean([a.rmse_phi_L_deg for a in acc]), _mean([a.rmse_theta_L_deg for a in acc]),
        _mean([a.rmse_phi_L_dot_deg_s for a in acc]), _mean([a.rmse_theta_L_dot_deg_s for a in acc]),
        _mean([a.detection_rate if nocable else r.detected_in_view for a, r in zip(acc, scores, strict=True)]),
        _mean([r.events_per_s for r in scores]), len(seeds),
        1.0 if nocable else _mean([r.in_view for r in scores]),
    )


def format_matrix(rows: list[CellScore], commit: str) -> str:
    """The table: one row per cell and detector, the target's verdict and the commit it was scored at."""
    lines = [
        "| cell | detector | phi_L | theta_L | phi_L rate | theta_L rate | detected | in view | Mev/s | target "
        "| commit |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.cell} | {r.detector} | {r.phi_deg:.2f} | {r.theta_deg:.2f} | {r.phi_dot_deg_s:.1f} | "
            f"{r.theta_dot_deg_s:.1f} | {100 * r.detected:.1f} % | {100 * r.in_view:.0f} % | "
            f"{r.events_per_s / 1e6:.2f} | "
            f"{'met' if r.meets_target() else 'NOT met'} | {commit} |"
        )
    return "\n".join(lines)


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "cableflight"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_matrix(patterns: list[str], seeds: list[int], detectors: list[str], duration_s: float,
               cache: Path | None, append: bool) -> int:
    """Score the cells matching the patterns; print the table and append it to docs/accuracy.md."""
    cells = [c for c in CELLS if any(fnmatch.fnmatchcase(c, p) for p in patterns)]
    if not cells:
        raise SystemExit(f"no cell matches {' '.join(patterns)}; cells: {', '.join(CELLS)}")
    rows: list[CellScore] = []
    with tempfile.TemporaryDirectory() as work:
        root = cache if cache is not None else Path(work)
        for cell in cells:
            for detector in detectors:
                rows.append(score_cell(cell, seeds, detector, duration_s, root))
                print(format_matrix(rows[-1:], "").splitlines()[-1], flush=True)
    commit = _commit()
    text = format_matrix(rows, commit)
    print(text)
    if append:
        met = sum(r.meets_target() for r in rows if r.detector == detectors[0])
        preamble = (f"Scene matrix, {duration_s:g} s per scene, seeds {' '.join(map(str, seeds))}, at {commit}: "
                    f"{met} of {len(cells)} cells within target with the {detectors[0]} detector.")
        append_section("accuracy.md", "Scene matrix", preamble, text + "\n")
    return 0
