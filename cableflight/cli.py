"""The `cableflight` command: argparse main(argv) -> exit code; no work at import time."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cableflight import __version__
from cableflight.errors import CableflightError

__all__ = ["main"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (and exit code 2), without the usage dump."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _percent(text: str) -> float:
    value = _non_negative_float(text)
    if value >= 100:
        raise argparse.ArgumentTypeError(f"must be under 100 (percent of the light's mean), got {text}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _scene_kind(name: str) -> Callable[[str], str]:
    """An argument checked against one of the simulator's lists (GROUNDS, MOTIONS), imported only when
    parsed: only simulate-events needs the simulator."""

    def check(text: str) -> str:
        from cableflight.sim import scenes

        kinds: tuple[str, ...] = getattr(scenes, name)
        if text not in kinds:
            raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(kinds)}")
        return text

    return check


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cableflight", description=__doc__)
    parser.add_argument("--version", action="version", version=f"cableflight {__version__}")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate-events", help="simulate a DAVIS 346 watching the cable (events + truth)")
    sim.add_argument("--scene", choices=["indoor", "outdoor"], default="indoor")
    sim.add_argument("--duration", type=_positive_float, default=5.0, metavar="S", help="seconds (default 5)")
    sim.add_argument("--seed", type=_seed, default=1, metavar="K")
    sim.add_argument("--out", type=Path, required=True, metavar="DIR")
    sim.add_argument("--format", choices=["npz", "h5", "txt"], default="npz", help="events file format")
    sim.add_argument("--ground", type=_scene_kind("GROUNDS"), metavar="KIND",
                     help="outdoor: the ground under the camera: blobs (default), plain, fine, lines, or the "
                          "photographs grass and gravel")
    sim.add_argument("--height", type=_positive_float, metavar="M", help="outdoor: flight height (8 m)")
    sim.add_argument("--no-cable", action="store_true", help="outdoor: the same flight, nothing hanging in view")
    sim.add_argument("--motion", type=_scene_kind("MOTIONS"), metavar="KIND",
                     help="outdoor: how the vehicle flies: hover, cruise (default) or aggressive")
    sim.add_argument("--no-sun", action="store_true", help="outdoor: an overcast sky, no shadows")
    sim.add_argument("--flicker", type=_percent, metavar="PCT",
                     help="the light's swing at 100 Hz in percent of its mean, as mains-lit lamps flicker (0)")

    est = sub.add_parser("estimate", help="estimate the cable state from an event file")
    est.add_argument("events", type=Path, metavar="EVENTS")
    est.add_argument("--config", type=Path, required=True, metavar="CONFIG")
    est.add_argument("--attitude", type=Path, metavar="CSV", help="t_s,roll_rad,pitch_rad,yaw_rad (B in W)")
    est.add_argument("--truth", type=Path, metavar="CSV", help="ground truth to compare with")
    est.add_argument("--out", type=Path, required=True, metavar="EST.csv")
    est.add_argument("--report", type=Path, metavar="R.json")
    est.add_argument("--plot", type=Path, metavar="FIG.png")

    demo = sub.add_parser("demo", help="simulate indoor and outdoor scenes, estimate, print the accuracy")
    demo.add_argument("--out", type=Path, default=Path("cableflight-demo"), metavar="DIR")
    demo.add_argument("--duration", type=_positive_float, default=4.0, metavar="S")
    demo.add_argument("--seed", type=_seed, default=1, metavar="K")

    _add_daemon(sub)
    _add_study(sub)
    _add_sitl(sub)
    _add_mission(sub)
    _add_events(sub)
    rec = sub.add_parser("record", help="record the live DAVIS 346 to rotated AEDAT 4.0 files")
    rec.add_argument("--duration", type=_positive_float, required=True, metavar="S")
    rec.add_argument("--out", type=Path, required=True, metavar="DIR")
    rec.add_argument("--serial", help="which camera, when several are plugged in")
    rec.add_argument("--config", type=Path, metavar="CONFIG", help="its [davis] section: filters, biases")
    return parser


def _add_daemon(sub: Any) -> None:
    fly = sub.add_parser("fly", help="the flight-companion daemon (what systemd runs)")
    fly.add_argument("--config", type=Path, required=True, metavar="CONFIG")
    fly.add_argument("--connect", metavar="URL", help="overrides [mavlink] connect, e.g. tcp:127.0.0.1:5760")
    fly.add_argument("--mission", type=Path, metavar="FILE", help="overrides [daemon] mission_file")
    fly.add_argument("--auto-start", action="store_true",
                     help="for SITL only: arm, take off and start once preflight passes (no operator)")
    fly.add_argument("--exit-when-done", action="store_true",
                     help="exit once the flight is DONE (landed, disarmed): for SITL and scripts; under systemd "
                          "the daemon stays up for the next flight")
    sim = sub.add_parser("sim", help="everything simulated: vehicle, camera, the real daemon; writes a report")
    sim.add_argument("--mission", type=Path, metavar="FILE", help="default: a 5 m square at 5 m")
    sim.add_argument("--config", type=Path, metavar="CONFIG", help="default: built-in")
    sim.add_argument("--out", type=Path, default=Path("cableflight-sim"), metavar="DIR")
    sim.add_argument("--timeout", type=_positive_float, default=300.0, metavar="S")
    # A breeze by default: in still air a hanging cable does not move, and an event camera sees only motion.
    sim.add_argument("--wind", type=float, default=1.0, metavar="M_S", help="mean wind from the west (default 1)")
    sim.add_argument("--gust", type=float, default=0.7, metavar="M_S", help="gust standard deviation (default 0.7)")
    ctl = sub.add_parser("ctl", help="operator commands to the running daemon")
    ctl.add_argument("command", choices=["start", "stop", "resume", "status"])
    ctl.add_argument("--socket", type=Path, metavar="PATH", help="default: [daemon] operator_socket of --config")
    ctl.add_argument("--config", type=Path, metavar="CONFIG")
    report = sub.add_parser("report", help="the flight report (plots, summary.json) from a flight log")
    report.add_argument("log", type=Path, metavar="LOG", help="a log directory or one flight-*.jsonl")
    report.add_argument("--out", type=Path, required=True, metavar="DIR")


def _add_study(sub: Any) -> None:
    study = sub.add_parser("study", help="closed-loop studies against the simulated plant")
    studies = study.add_subparsers(dest="study", required=True, parser_class=_Parser)
    feedback = studies.add_parser("feedback", help="Fig. 8: event vs 30 FPS frame vs no cable feedback")
    feedback.add_argument("--config", type=Path, metavar="CONFIG", help="default: built-in, 3.8 m cable")
    feedback.add_argument("--seed", type=_seed, default=1, metavar="K", help="wind gusts and sensor noise")
    feedback.add_argument("--duration", type=_positive_float, default=45.0, metavar="S", help="seconds per flight")
    feedback.add_argument("--json", type=Path, metavar="FILE")
    feedback.add_argument("--plot", type=Path, metavar="FIG.png")


def _add_sitl(sub: Any) -> None:
    sitl = sub.add_parser("sitl", help="a simulated ArduCopter on TCP, where ArduPilot SITL listens")
    sitl.add_argument("--config", type=Path, metavar="CONFIG", help="vehicle and cable (default: built-in)")
    sitl.add_argument("--host", default="127.0.0.1")
    sitl.add_argument("--port", type=_port, default=5760)
    sitl.add_argument("--speedup", type=_positive_float, default=1.0, help="sim time per wall second")
    sitl.add_argument("--home", type=_home, default=(-35.363262, 149.165237, 584.0), metavar="LAT,LON,ALT",
                      help="default: SITL's CMAC field")
    sitl.add_argument("--wind", type=float, default=0.0, metavar="M_S", help="mean wind from the west")
    sitl.add_argument("--gust", type=float, default=0.0, metavar="M_S", help="gust standard deviation")
    sitl.add_argument("--signing-key-file", metavar="FILE",
                      help="sign every link with this MAVLink 2 key (32 raw bytes or 64 hex digits) and drop "
                           "frames without a good signature, as ArduPilot does once SETUP_SIGNING set one")
    sitl.add_argument("--seed", type=_seed, default=0, metavar="K")


def _add_mission(sub: Any) -> None:
    mission = sub.add_parser("mission", help="mission files: show, upload, download")
    missions = mission.add_subparsers(dest="mission", required=True, parser_class=_Parser)
    show = missions.add_parser("show", help="items, reference points and fence of a .plan or .waypoints")
    show.add_argument("file", type=Path, metavar="FILE")
    upload = missions.add_parser("upload", help="upload a mission file to the vehicle")
    upload.add_argument("file", type=Path, metavar="FILE")
    upload.add_argument("--connect", required=True, metavar="URL", help="e.g. tcp:127.0.0.1:5760")
    upload.add_argument("--timeout", type=_positive_float, default=10.0, metavar="S")
    download = missions.add_parser("download", help="download the vehicle's mission (.plan or .waypoints)")
    download.add_argument("out", type=Path, metavar="OUT")
    download.add_argument("--connect", required=True, metavar="URL")
    download.add_argument("--timeout", type=_positive_float, default=10.0, metavar="S")


def _add_events(sub: Any) -> None:
    events = sub.add_parser("events", help="event files: info, convert")
    verbs = events.add_subparsers(dest="events", required=True, parser_class=_Parser)
    info = verbs.add_parser("info", help="format, resolution, count, duration, rates, polarity balance")
    info.add_argument("file", type=Path, metavar="FILE")
    convert = verbs.add_parser("convert", help="convert between event formats (the output's suffix decides)")
    convert.add_argument("input", type=Path, metavar="IN")
    convert.add_argument("output", type=Path, metavar="OUT")
    convert.add_argument("--width", type=int, default=346, help="when the input does not state it")
    convert.add_argument("--height", type=int, default=260)
    view = verbs.add_parser("view", help="the u-v-t point cloud of one window and its filtered stages")
    view.add_argument("file", type=Path, metavar="FILE")
    view.add_argument("--at", type=_non_negative_float, required=True, metavar="T",
                      help="window end, s after the first event")
    view.add_argument("--out", type=Path, required=True, metavar="PNG")
    view.add_argument("--config", type=Path, metavar="CONFIG", help="voxel and cluster settings")


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value < 65536:
        raise argparse.ArgumentTypeError(f"port out of range: {value}")
    return value


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT in degrees and metres, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"latitude/longitude out of range: {text!r}")
    return lat, lon, alt


def _commands() -> dict[str, Callable[[argparse.Namespace], int]]:
    from cableflight import commands

    return {"simulate-events": commands.simulate_events, "estimate": commands.estimate, "demo": commands.demo,
            "study": commands.study_feedback, "sitl": commands.sitl, "mission": _mission_command,
            "events": _events_command, "record": commands.record, "fly": commands.fly, "sim": commands.sim,
            "ctl": commands.ctl, "report": commands.report}


def _events_command(args: argparse.Namespace) -> int:
    from cableflight import commands

    return {"info": commands.events_info, "convert": commands.events_convert,
            "view": commands.events_view}[args.events](args)


def _mission_command(args: argparse.Namespace) -> int:
    from cableflight import commands

    return {"show": commands.mission_show, "upload": commands.mission_upload,
            "download": commands.mission_download}[args.mission](args)


def _single_threaded_blas() -> None:
    """One BLAS thread per process, unless the user says otherwise. Our matrices are small (3x3 rotations of
    90k rays, 13-state QPs): BLAS threads only spin-wait, and on a 2-core machine that took a third of the
    cores from the estimator and the solver (the simulated camera used 1.4 cores, 0.4 with one thread).
    Set before numpy loads; the spawned worker processes inherit it."""
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; errors print one line to stderr and give a non-zero exit code."""
    _single_threaded_blas()
    args = _build_parser().parse_args(argv)
    from cableflight.logs import configure_logging

    configure_logging(args.log_level)
    try:
        return _commands()[args.command](args)
    except CableflightError as exc:
        print(f"cableflight: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:
        # An output that cannot be written (missing folder, permissions, full disk): name it, no traceback.
        where = exc.filename if exc.filename is not None else "output"
        print(f"cableflight: error: {where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("cableflight: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_ERROR


if __name__ == "__main__":
    raise SystemExit(main())
