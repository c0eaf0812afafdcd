"""The estimator's commands: simulate-events, estimate, demo, study feedback, and run_estimate, their core
(read a recording, estimate with every stage timed, score against truth)."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from cableflight.commands.progress import progress
from cableflight.config import Config, load_config
from cableflight.errors import CableflightError, InputFileError
from cableflight.estimation.attitude import AttitudeTrack
from cableflight.estimation.offline import EstimateTable, StageClock, estimate_recording
from cableflight.estimation.report import (
    TRUTH_HEADER,
    Accuracy,
    accuracy,
    format_accuracy,
    plot_estimates,
    stage_timings,
)
from cableflight.events.formats import read_events
from cableflight.events.types import Recording
from cableflight.logs import get_logger
from cableflight.tables import read_table, write_table

__all__ = ["EstimateRun", "demo", "estimate", "read_attitude", "run_estimate", "simulate_events", "study_feedback"]

log = get_logger("cableflight.cli")
ESTIMATE_HEADER = (
    "t_s", "phi_L_rad", "theta_L_rad", "phi_L_dot_rad_s", "theta_L_dot_rad_s", "u_L_px", "v_L_px", "detected",
)
_SUFFIX = {"npz": ".npz", "h5": ".h5", "txt": ".txt"}


def simulate_events(args: argparse.Namespace) -> int:
    """cableflight simulate-events."""
    from cableflight.sim.recording import write_recording
    from cableflight.sim.scenes import LOAD_CLEARANCE_M, OutdoorVariant, make_scene, simulate

    min_height_m = LOAD_CLEARANCE_M + 0.5

    variant = None
    if (args.ground is not None or args.height is not None or args.no_cable or args.motion is not None
            or args.no_sun):
        if args.scene != "outdoor":
            raise CableflightError(
                "simulate-events: --ground, --height, --motion, --no-cable and --no-sun apply to --scene outdoor only")
        if args.height is not None and args.height < min_height_m:
            raise CableflightError(f"simulate-events: --height {args.height:g} m: the outdoor flight needs at "
                                   f"least {min_height_m:g} m for its load to hang clear of the ground")
        variant = OutdoorVariant(args.ground or "blobs", args.height or 8.0, not args.no_cable, args.motion or "cruise",
                                 not args.no_sun)
    spec = make_scene(args.scene, args.seed, variant)
    if args.flicker:
        spec = replace(spec, flicker_depth=args.flicker / 100.0)
    with progress(total=100, unit="%", desc=f"simulating {args.scene}") as bar:
        last = [0]

        def advance(fraction: float) -> None:
            step = int(100 * fraction) - last[0]
            if step > 0:
                bar.update(step)
                last[0] += step

        scene = simulate(spec, args.duration, args.seed, progress=advance)
    paths = write_recording(scene, args.out, "events" + _SUFFIX[args.format])
    log.info("simulated", scene=args.scene, seed=args.seed, duration_s=args.duration,
             events=int(scene.events.shape[0]), events_per_s=round(scene.stats["events_per_s"]),
             out=str(args.out))
    for name, path in paths.items():
        print(f"{name:>9}: {path}")
    return 0


@dataclass(frozen=True, slots=True)
class EstimateRun:
    """What one `estimate` produced."""

    table: EstimateTable
    accuracy: Accuracy | None
    timings: dict[str, dict[str, float]]
    recording: Recording
    truth: dict[str, npt.NDArray[np.float64]] | None


def _check_sensor(recording: Recording, config: Config, source: Path) -> None:
    cam = config.camera
    if recording.width is not None and (recording.width, recording.height) != (cam.width, cam.height):
        raise InputFileError(
            f"{source}: recorded by a {recording.width}x{recording.height} sensor, but the config's [camera] "
            f"is {cam.width}x{cam.height}"
        )
    if recording.events.shape[0]:
        for axis, size in (("x", cam.width), ("y", cam.height)):
            top = int(recording.events[axis].max())
            if top >= size:
                raise InputFileError(f"{source}: event {axis} = {top} lies outside the config's [camera] sensor")


def read_attitude(path: Path | None) -> AttitudeTrack | None:
    """The attitude track of an attitude CSV (t_s, roll, pitch, yaw of B in W), None without one."""
    if path is None:
        return None
    cols = read_table(path, ("t_s", "roll_rad", "pitch_rad", "yaw_rad"))
    return AttitudeTrack.from_samples(np.round(cols["t_s"] * 1e6), cols["roll_rad"], cols["pitch_rad"], cols["yaw_rad"])


def run_estimate(events_path: Path, config_path: Path, attitude_path: Path | None = None,
                 truth_path: Path | None = None, detector: str | None = None) -> EstimateRun:
    """Read, estimate (timing every stage) and, with truth, score: the core of `estimate`. detector
    overrides the config's [estimator] detector (the benchmarks compare both on one recording)."""
    config = load_config(config_path)
    if detector is not None:
        config = config.with_detector(detector)
    recording = read_events(events_path)
    _check_sensor(recording, config, events_path)
    track = read_attitude(attitude_path)
    truth = read_table(truth_path, TRUTH_HEADER) if truth_path is not None else None
    clock = StageClock()
    with progress(total=int(recording.events.shape[0]), unit="ev", desc="estimating") as bar:
        table = estimate_recording(recording.events, config, track, clock, progress=bar.update)
    score = accuracy(table, truth) if truth is not None else None
    return EstimateRun(table, score, stage_timings(clock.samples), recording, truth)


def _write_estimates(path: Path, table: EstimateTable) -> None:
    columns = [table.t_us / 1e6, table.phi_L, table.theta_L, table.phi_L_dot, table.theta_L_dot,
               table.u_L, table.v_L, table.detected.astype(float)]
    write_table(path, ESTIMATE_HEADER, columns, ["%.6f"] + ["%.6f"] * 4 + ["%.3f"] * 2 + ["%d"])


def _report(run: EstimateRun, events_path: Path) -> dict[str, Any]:
    rec = run.recording
    return {
        "events_file": str(events_path),
        "format": rec.format,
        "events": int(rec.events.shape[0]),
        "duration_s": rec.duration_us / 1e6,
        "events_per_s": rec.events.shape[0] / max(rec.duration_us / 1e6, 1e-9),
        "updates": int(run.table.t_us.shape[0]),
        "accuracy": run.accuracy.as_dict() if run.accuracy else None,
        "timings_us": run.timings,
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                    "processor": platform.processor() or platform.machine()},
    }


def estimate(args: argparse.Namespace) -> int:
    """cableflight estimate."""
    run = run_estimate(args.events, args.config, args.attitude, args.truth)
    _write_estimates(args.out, run.table)
    if args.report is not None:
        args.report.write_text(json.dumps(_report(run, args.events), indent=2) + "\n", encoding="utf-8")
    if args.plot is not None:
        plot_estimates(run.table, run.truth, args.plot)
    total = run.timings.get("total", {})
    log.info("estimated", updates=int(run.table.t_us.shape[0]), out=str(args.out),
             update_median_us=round(total.get("median_us", float("nan")), 1),
             update_p99_us=round(total.get("p99_us", float("nan")), 1))
    if run.accuracy is not None:
        print(format_accuracy([(args.events.parent.name or str(args.events), run.accuracy)]))
    return 0


def demo(args: argparse.Namespace) -> int:
    """cableflight demo: a fresh indoor and outdoor scene through simulate-events and estimate."""
    from cableflight.sim.recording import write_recording
    from cableflight.sim.scenes import make_scene, simulate

    rows: list[tuple[str, Accuracy]] = []
    for name in ("indoor", "outdoor"):
        out = args.out / name
        log.info("simulating", scene=name, seed=args.seed, duration_s=args.duration, out=str(out))
        scene = simulate(make_scene(name, args.seed), args.duration, args.seed)
        paths = write_recording(scene, out)
        run = run_estimate(paths["events"], paths["config"], paths["attitude"], paths["truth"])
        _write_estimates(out / "estimate.csv", run.table)
        (out / "report.json").write_text(json.dumps(_report(run, paths["events"]), indent=2) + "\n")
        plot_estimates(run.table, run.truth, out / "estimate.png")
        if run.accuracy is not None:
            rows.append((f"{name} (seed {args.seed})", run.accuracy))
    print(format_accuracy(rows))
    print(f"\nfiles: {args.out}/{{indoor,outdoor}}/ (events, truth, estimate.csv, report.json, estimate.png)")
    return 0


def study_feedback(args: argparse.Namespace) -> int:
    """cableflight study feedback: Fig. 8's comparison of cable feedback pipelines, in simulation."""
    from cableflight.sim.study import feedback_study, plot_feedback_study

    config = load_config(args.config) if args.config else Config()
    if args.config is None:
        # The paper's outdoor flight: a 3.8 m cable.
        config = config.model_copy(update={"cable": config.cable.model_copy(update={"length_m": 3.8})})
    log.info("study_feedback", seed=args.seed, duration_s=args.duration, cable_length_m=config.cable.length_m)
    arms = feedback_study(config, seed=args.seed, duration_s=args.duration)
    print(f"{'feedback':<10}{'max swing':>12}{'rms swing':>12}{'mission time':>15}")
    print(f"{'':<10}{'deg':>12}{'deg':>12}{'s':>15}")
    for name, arm in arms.items():
        done = f"{arm.mission_time_s:.1f}" if arm.mission_time_s is not None else "not done"
        print(f"{name:<10}{arm.max_swing_deg:>12.1f}{arm.rms_swing_deg:>12.1f}{done:>15}")
    ratio = arms["event"].max_swing_deg / arms["frame"].max_swing_deg
    print(f"\nmax swing, event / frame: {ratio:.2f} (the paper: 14.13 / 21.95 = 0.64)")
    if args.json:
        args.json.write_text(json.dumps({name: arm.summary() for name, arm in arms.items()}, indent=2) + "\n")
    if args.plot:
        plot_feedback_study(arms, str(args.plot))
    return 0
