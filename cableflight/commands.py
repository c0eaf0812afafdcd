"""The work behind each CLI subcommand: read inputs, call the pure core, write outputs, log."""

from __future__ import annotations

import argparse
import json
import platform
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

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

EXIT_MISSION_FAILED = 3  # the simulated mission did not complete (the report says why)

__all__ = [
    "EstimateRun",
    "demo",
    "estimate",
    "events_convert",
    "events_info",
    "events_view",
    "mission_download",
    "mission_show",
    "mission_upload",
    "record",
    "record_from_camera",
    "run_estimate",
    "simulate_events",
    "sitl",
    "study_feedback",
]

log = get_logger("cableflight.cli")

ESTIMATE_HEADER = (
    "t_s", "phi_L_rad", "theta_L_rad", "phi_L_dot_rad_s", "theta_L_dot_rad_s", "u_L_px", "v_L_px", "detected",
)
_SUFFIX = {"npz": ".npz", "h5": ".h5", "txt": ".txt"}


def simulate_events(args: argparse.Namespace) -> int:
    """cableflight simulate-events."""
    from cableflight.sim.recording import write_recording
    from cableflight.sim.scenes import OutdoorVariant, make_scene, simulate

    variant = None
    if args.ground is not None or args.height is not None or args.no_cable or args.motion is not None:
        if args.scene != "outdoor":
            raise CableflightError(
                "simulate-events: --ground, --height, --motion and --no-cable apply to --scene outdoor only")
        variant = OutdoorVariant(args.ground or "blobs", args.height or 8.0, not args.no_cable, args.motion or "cruise")
    spec = make_scene(args.scene, args.seed, variant)
    with _progress(total=100, unit="%", desc=f"simulating {args.scene}") as bar:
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
    with _progress(total=int(recording.events.shape[0]), unit="ev", desc="estimating") as bar:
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


class _NullBar:
    def update(self, n: float = 1) -> None:
        """Nothing: not a terminal."""

    def __enter__(self) -> _NullBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def _progress(total: int, unit: str, desc: str) -> Any:
    """A tqdm bar on a terminal, nothing when stderr is a pipe or journald."""
    if not sys.stderr.isatty():
        return _NullBar()
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, unit_scale=True, desc=desc, leave=False)


def sitl(args: argparse.Namespace) -> int:
    """cableflight sitl: the simulated ArduCopter on TCP, where SITL listens, until interrupted."""
    import asyncio

    from cableflight.sim.plant import Plant, PlantState, plant_params_from_config
    from cableflight.sim.sitl_server import SitlServer
    from cableflight.sim.vehicle import SimulatedCopter

    config = load_config(args.config) if args.config else Config()
    params = plant_params_from_config(config, (args.wind, 0.0, 0.0), args.gust, hover_learns_load=True)
    vehicle = SimulatedCopter(Plant(params, PlantState.at_rest([0.0, 0.0, 0.0]), seed=args.seed), args.home,
                              seed=args.seed)
    server = SitlServer(vehicle, args.host, args.port, args.speedup)
    print(f"simulated ArduCopter on tcp:{args.host}:{args.port} (speedup {args.speedup:g}); Ctrl-C stops it",
          file=sys.stderr)
    try:
        asyncio.run(server.run())
    except OSError as exc:  # the port is taken (ArduPilot SITL itself?) or the address is not ours
        raise CableflightError(f"tcp:{args.host}:{args.port}: cannot listen: {exc.strerror or exc}") from None
    return 0


def mission_show(args: argparse.Namespace) -> int:
    """cableflight mission show: the items, the NMPC's reference points and the fence of a mission file."""
    from cableflight.mission.files import read_mission
    from cableflight.mission.plan import COMMAND_NAMES

    mission = read_mission(args.file)
    print(f"home: {mission.home[0]:.7f}, {mission.home[1]:.7f}, {mission.home[2]:.1f} m AMSL")
    print(f"{'seq':>4} {'command':<22}{'frame':>6}{'lat':>14}{'lon':>14}{'alt m':>8}")
    for item in mission.items:
        print(f"{item.seq:>4} {COMMAND_NAMES[item.command]:<22}{item.frame:>6}{item.x:>14.7f}{item.y:>14.7f}"
              f"{item.z:>8.1f}")
    print("\nreference points (ENU from home, m):")
    for i, (e, n, u) in enumerate(mission.reference_points(), start=1):
        print(f"{i:>4} east {e:8.2f}  north {n:8.2f}  up {u:6.2f}")
    fence = mission.fence
    print(f"\ngeofence: {len(fence.polygons)} polygon(s), {len(fence.circles)} circle(s)")
    return 0


def mission_upload(args: argparse.Namespace) -> int:
    """cableflight mission upload FILE --connect URL."""
    from cableflight.mission.files import read_mission

    mission = read_mission(args.file)
    count = _with_autopilot(args.connect, args.timeout, lambda link: _upload(link, mission))
    print(f"uploaded {count} items (home + {count - 1}) to {args.connect}")
    return 0


def mission_download(args: argparse.Namespace) -> int:
    """cableflight mission download OUT --connect URL (.plan or .waypoints by the file name)."""
    from cableflight.mission.files import write_plan, write_waypoints
    from cableflight.mission.plan import Mission, MissionError

    items = _with_autopilot(args.connect, args.timeout, _download)
    if not items:
        raise MissionError(f"{args.connect}: the vehicle holds no mission")
    home, rest = items[0], tuple(items[1:])
    mission = Mission((home.x, home.y, home.z), rest)
    (write_plan if args.out.suffix == ".plan" else write_waypoints)(mission, args.out)
    print(f"downloaded {len(items)} items to {args.out}")
    return 0


async def _upload(link: Any, mission: Any) -> int:
    from cableflight.mavlink.mission_transfer import upload_mission

    items = mission.autopilot_items()
    await upload_mission(link, items)
    return len(items)


async def _download(link: Any) -> Any:
    from cableflight.mavlink.mission_transfer import download_mission

    return await download_mission(link)


def _with_autopilot(url: str, timeout_s: float, job: Any) -> Any:
    """Connect, wait for the autopilot, run `await job(link)`, disconnect; errors come out as one line."""
    import asyncio

    from cableflight.mavlink.link import MavLink
    from cableflight.mavlink.transport import LinkError

    async def main() -> Any:
        link = MavLink(url)
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(link.run(), name="mavlink-link")
            try:
                if not await link.wait_connected(timeout_s):
                    raise LinkError(f"{url}: no autopilot heartbeat within {timeout_s:g} s")
                return await job(link)
            finally:
                task.cancel()

    try:
        return asyncio.run(main())
    except ExceptionGroup as group:
        first: BaseException = group
        while isinstance(first, BaseExceptionGroup):
            first = first.exceptions[0]
        if isinstance(first, CableflightError):
            raise first from None
        raise


def events_info(args: argparse.Namespace) -> int:
    """cableflight events info FILE."""
    from cableflight.events.summary import summarise

    for line in summarise(read_events(args.file)).lines():
        print(line)
    return 0


def events_convert(args: argparse.Namespace) -> int:
    """cableflight events convert IN OUT: any readable format to any writable one (by OUT's suffix)."""
    from cableflight.events.formats import write_events

    recording = read_events(args.input)
    width, height = recording.width or args.width, recording.height or args.height
    write_events(args.output, recording.events, width, height)
    print(f"{len(recording.events):,} events: {args.input} ({recording.format}) -> {args.output}")
    return 0


def record(args: argparse.Namespace) -> int:
    """cableflight record --duration S --out DIR: raw events from the live camera, as rotated AEDAT 4.0 files."""
    from cableflight.events.davis import camera_from_config, find_davis

    config = load_config(args.config).davis if args.config else Config().davis
    camera = camera_from_config(find_davis(args.serial or config.serial), config)
    files, count = record_from_camera(camera, args.out, args.duration)
    print(f"recorded {count:,} events in {len(files)} file(s) under {args.out}")
    return 0


def record_from_camera(camera: Any, out: Path, duration_s: float, max_bytes: int = 512 << 20) -> tuple[list[Path], int]:
    """Open, configure and stream `camera` for duration_s into a Recorder; the files and the event count."""
    import queue
    import time

    from cableflight.events.recorder import Recorder

    info = camera.open()
    camera.configure()
    recorder = Recorder(out, info.width, info.height, max_bytes, f"DAVIS346_{info.serial}")
    batches: queue.Queue[Any] = queue.Queue(maxsize=4096)
    camera.start(batches.put)
    count = 0
    deadline = time.monotonic() + duration_s
    try:
        while time.monotonic() < deadline or not batches.empty():
            try:
                batch = batches.get(timeout=0.05)
            except queue.Empty:
                if not camera.streaming:
                    break
                continue
            recorder.events(batch)
            count += len(batch)
    finally:
        camera.stop()
        recorder.close()
    if camera.error is not None:
        raise camera.error
    return recorder.files, count


def events_view(args: argparse.Namespace) -> int:
    """cableflight events view FILE --at T --out PNG: the window ending T s after the first event."""
    from cableflight.estimation.view import plot_window, window_stages

    recording = read_events(args.file)
    if len(recording.events) == 0:
        raise InputFileError(f"{args.file}: no events")
    config = load_config(args.config) if args.config else Config()
    if recording.width and recording.height:
        camera = config.camera.model_copy(update={"width": recording.width, "height": recording.height,
                                                 "cx": recording.width / 2, "cy": recording.height / 2})
        config = config.model_copy(update={"camera": camera})
    t0 = int(recording.events["t"][0])
    t_end = t0 + round(args.at * 1e6)
    if t_end > int(recording.events["t"][-1]):
        raise InputFileError(f"{args.file}: --at {args.at} s is past the recording's end "
                             f"({recording.duration_us / 1e6:.3f} s)")
    stages = window_stages(recording.events, t_end, config)
    plot_window(stages, args.out, f"{args.file.name}: {config.estimator.window_ms:g} ms ending at {args.at:g} s")
    print(f"{args.out}: " + ", ".join(f"{name} {len(pts):,}" for name, pts in stages.items()))
    return 0


def fly(args: argparse.Namespace) -> int:
    """cableflight fly: the daemon, until SIGTERM/SIGINT (a clean stop) or a fatal error."""
    import asyncio
    import signal

    from cableflight.daemon import Daemon
    from cableflight.mission.files import read_mission

    config = load_config(args.config)
    mission_file = args.mission or config.daemon.mission_file
    mission = read_mission(mission_file) if mission_file else None

    async def main() -> None:
        daemon = Daemon(config, mission, connect=args.connect, auto_start=args.auto_start)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, daemon.stop)
        await daemon.run()

    asyncio.run(main())
    return 0


def sim(args: argparse.Namespace) -> int:
    """cableflight sim: simulated vehicle + simulated camera + the real daemon; prints the report's summary."""
    from cableflight.mission.files import read_mission
    from cableflight.sim.dry_run import DryRun, dry_run_config, square_mission

    config = load_config(args.config) if args.config else dry_run_config()
    mission = read_mission(args.mission) if args.mission else square_mission()
    sitl_args = ("--wind", str(args.wind), "--gust", str(args.gust))
    summary = DryRun(config, mission, args.out, args.timeout, sitl_args).run()
    print(json.dumps({k: v for k, v in summary.items() if k != "transitions"}, indent=2))
    print(f"report: {args.out / 'report'} (plots and summary.json); flight log: {args.out / 'logs'}")
    return 0 if summary["mission_completed"] else EXIT_MISSION_FAILED


def ctl(args: argparse.Namespace) -> int:
    """cableflight ctl start|stop|resume|status: one operator command to the running daemon."""
    import asyncio

    from cableflight.runtime.operator import send_command

    if args.socket is not None:
        path = args.socket
    else:
        path = Path((load_config(args.config) if args.config else Config()).daemon.operator_socket)
    reply = asyncio.run(send_command(path, args.command))
    print(json.dumps(reply))
    return 0 if reply.get("ok") else 1


def report(args: argparse.Namespace) -> int:
    """cableflight report LOG --out DIR."""
    from cableflight.report import write_report

    summary = write_report(args.log, args.out)
    print(json.dumps({k: v for k, v in summary.items() if k != "transitions"}, indent=2))
    return 0
