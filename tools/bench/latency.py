"""End-to-end latency of the daemon: from the newest event in an estimate's window to the SET_ATTITUDE_TARGET
that used it leaving for the autopilot, at indoor and outdoor event rates, and the daemon's CPU.

Usage:
    python tools/bench/latency.py [--duration S] [--seed K] [--scenes indoor,outdoor,fine]
                                  [--detector pencil|rules] [--no-append]

Scenes: indoor (0.16 Mev/s), outdoor over blob ground (1.4 Mev/s), fine (the outdoor flight at 12 m over
ground textured to the pixel, thinned to 3 Mev/s).

For each scene a simulated recording (made once, cached under $CABLEFLIGHT_CACHE/bench) is replayed in real
time as the daemon's event source (standing in for the USB reader), while the real daemon (estimator worker
process, NMPC, MAVLink link) flies the simulated ArduCopter (`cableflight sitl`, its own process) along a long
leg. Once the daemon streams, every target sent is timed against the host arrival of the newest event in the
estimate it used (the daemon's own "sent" records). CPU is the daemon's process plus its estimator worker,
over the same window, in cores. Both scenes run in one invocation so their ratio is taken under the same load.
Just before each scene the same NMPC is built in this process and stepped alone at the control loop's
100 Hz (`standalone`), as the daemon steps it (in a thread from an event loop, the preparation after): the
daemon's step (its "step" stage: the solve in its thread, and the hand-over back to the event loop) is
printed against it as a ratio, which holds across these machines' 2-3x day-to-day changes where
milliseconds do not. The hand-over is timed on both sides: since the step is RTI's feedback phase alone
(0.2-0.5 ms), the thread hop (0.1-0.3 ms here) is no longer lost in it, and the ratio is to tell what the
daemon's other work costs the step (the GIL, the cores), not what a thread costs. At 100 Hz, not back to
back: on these machines a solve after 8 ms idle takes about 1.9x one straight after another (cold caches),
and the daemon's solves come 10 ms apart.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import contextlib  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from record import append_section  # noqa: E402

from cableflight.config import Config, load_config  # noqa: E402
from cableflight.control.compiled import default_cache_dir  # noqa: E402
from cableflight.control.loop import ControlLoop  # noqa: E402
from cableflight.control.nmpc import make_nmpc  # noqa: E402
from cableflight.control.ocp import spec_from_config  # noqa: E402
from cableflight.daemon import Daemon  # noqa: E402
from cableflight.events.formats import read_events, write_events  # noqa: E402
from cableflight.flightlog import read_flight_log  # noqa: E402
from cableflight.mission.states import Action, FlightState  # noqa: E402
from cableflight.runtime.cpu import process_cpu_s  # noqa: E402
from cableflight.runtime.sources import ReplayFeed  # noqa: E402
from cableflight.sim.dry_run import (  # noqa: E402
    DEFAULT_HOME,
    dry_run_config,
    free_port,
    leg_mission,
    start_sitl,
    stop_process,
)
from cableflight.sim.recording import config_toml  # noqa: E402

STAGES = ("to_estimate", "to_step", "step", "to_wire")


@dataclass
class SceneResult:
    scene: str
    events_per_s: float
    targets_per_s: float
    e2e_ms: np.ndarray
    # Where the time went, per target (the daemon's own "sent" records): the newest event's arrival -> its
    # estimate collected (the worker, its queue), -> the step's start, the step (NMPC in its thread), -> wire.
    stages_ms: dict[str, np.ndarray]
    daemon_cores: float
    worker_cores: float
    standalone_ms: np.ndarray  # the same NMPC stepped alone in this process just before the scene


# "fine": the outdoor flight at 12 m over ground textured to the pixel, thinned to this rate (issue 27's
# end-to-end case: the hard ground at 3 Mev/s).
FINE_RATE_EV_S = 3e6


def _recording(scene: str, duration_s: float, seed: int) -> Path:
    out = default_cache_dir() / "bench" / f"{scene}-{duration_s:g}s-seed{seed}"
    if not (out / "config.toml").exists():
        print(f"simulating the {scene} recording once ({duration_s:g} s) into {out} ...", flush=True)
        fine = ["--scene", "outdoor", "--ground", "fine", "--height", "12"]
        variant = fine if scene == "fine" else ["--scene", scene]
        subprocess.run([sys.executable, "-m", "cableflight", "--log-level", "warning", "simulate-events", *variant,
                        "--duration", str(duration_s), "--seed", str(seed), "--out", str(out)], check=True)
        if scene == "fine":
            _thin(out / "events.npz", FINE_RATE_EV_S, seed)
    return out


def _thin(path: Path, rate_ev_s: float, seed: int) -> None:
    """Keep events at random so that about rate_ev_s remain (config.toml is rewritten last, as a mark)."""
    recording = read_events(path)
    events = recording.events
    span_s = max((int(events["t"][-1]) - int(events["t"][0])) / 1e6, 1e-9)
    keep = np.random.default_rng(seed).random(events.shape[0]) < rate_ev_s * span_s / max(events.shape[0], 1)
    config = path.with_name("config.toml")
    text = config.read_text(encoding="utf-8")
    config.unlink()
    width, height = recording.width or 346, recording.height or 260  # what the simulator wrote it with
    write_events(path, events[keep], width, height)
    config.write_text(text, encoding="utf-8")


def _config(recording: Path, state_dir: Path, detector: str | None = None) -> Config:
    """The dry run's vehicle and NMPC, the recording's camera, mount, cable and estimator (its detector
    swapped when given), replayed."""
    scene, base = load_config(recording / "config.toml"), dry_run_config()
    if detector is not None:
        scene = scene.with_detector(detector)
    events = next(recording.glob("events.*"))
    daemon = base.daemon.model_copy(update={"source": "replay", "replay_file": str(events), "state_dir": str(state_dir),
                                            "nmpc_deadline_ms": 40.0})
    return base.model_copy(update={"camera": scene.camera, "mount": scene.mount, "cable": scene.cable,
                                   "estimator": scene.estimator, "daemon": daemon})


@contextlib.contextmanager
def _vehicle(config_file: Path, port: int) -> Iterator[subprocess.Popen[bytes]]:
    gusts = ("--wind", "1.0", "--gust", "0.7")  # as the dry run: a still cable gives no events
    proc = start_sitl(port, DEFAULT_HOME, config_file, config_file.with_name("sitl.log"), gusts)
    try:
        yield proc
    finally:
        stop_process(proc)


def standalone_step_ms(config: Config, steps: int = 300, period_s: float = 0.01) -> np.ndarray:
    """The daemon's NMPC stepped alone here every period_s, from hover 40 m short of its waypoint with a small
    swing, as the control loop calls it: from an event loop, in a thread (asyncio.to_thread), then the next
    step's preparation in the thread (untimed, as in the daemon once its target is out). Each step's time,
    thread hop and back included, ms (the first 50, warming up, left out)."""
    loop = ControlLoop(make_nmpc(config.nmpc.backend, spec_from_config(config)), math.inf)
    rng = np.random.default_rng(0)
    vehicle, target = np.array([0.0, 0.0, 2.0, 0, 0, 0, 0, 0, 0]), np.array([40.0, 0.0, 2.0])
    tension = config.cable.load_mass_kg * 9.80665

    async def run() -> list[float]:
        times = []
        for i in range(steps + 50):
            swing = np.radians([3.0 * math.sin(i / 20), 3.0 * math.cos(i / 20), 0.0, 0.0])
            cable = swing + 1e-3 * rng.standard_normal(4)
            started = time.perf_counter()
            await asyncio.to_thread(loop.step, period_s * i, vehicle, cable, Action.CONTROL_NORMAL, target, 0.0,
                                    tension)
            times.append(1000 * (time.perf_counter() - started))
            await asyncio.to_thread(loop.prepare, tension, period_s)
            await asyncio.sleep(max(0.0, period_s - (time.perf_counter() - started)))
        return times

    return np.array(asyncio.run(run())[50:])


async def until_streaming(daemon: Daemon, timeout_s: float) -> None:
    """Until the daemon streams (ACTIVE); SystemExit naming the state and why if it stops short of it."""
    async with asyncio.timeout(timeout_s):
        while daemon.state is not FlightState.ACTIVE:
            if daemon.state in (FlightState.FAILSAFE, FlightState.HOLD, FlightState.DONE):
                raise SystemExit(f"the daemon went to {daemon.state.value} before streaming ({daemon.verdict.reason})")
            await asyncio.sleep(0.05)


async def _measure(daemon: Daemon, window_s: float) -> tuple[float, float, float, float, float]:
    """Wait for streaming, then measure over the window (or until the recording ends)."""
    await until_streaming(daemon, 90.0)
    assert isinstance(daemon.source, ReplayFeed) and daemon.worker.pid is not None
    replay, worker_pid = daemon.source.source, daemon.worker.pid
    t0, cpu0, wcpu0, ev0 = time.monotonic(), time.process_time(), process_cpu_s(worker_pid), replay.delivered
    while time.monotonic() - t0 < window_s and not replay.done.is_set():
        await asyncio.sleep(0.05)
    t1, cpu1, wcpu1, ev1 = time.monotonic(), time.process_time(), process_cpu_s(worker_pid), replay.delivered
    if wcpu0 is None or wcpu1 is None:
        raise RuntimeError("the estimator worker's CPU time is not readable (/proc)")
    return t0, t1, cpu1 - cpu0, wcpu1 - wcpu0, (ev1 - ev0) / (t1 - t0)


def run_scene(scene: str, recording: Path, window_s: float, keep: Path | None = None,
              detector: str | None = None) -> SceneResult:
    with tempfile.TemporaryDirectory() as tmp:
        state = keep / scene if keep else Path(tmp)
        state.mkdir(parents=True, exist_ok=True)
        config = _config(recording, state, detector)
        standalone = standalone_step_ms(config)
        config_file = state / "config.toml"
        config_file.write_text(config_toml(config), encoding="utf-8")
        port = free_port()
        with _vehicle(config_file, port):
            # Take off to 2 m and head 40 m east: the daemon streams for the whole benchmark window.
            daemon = Daemon(config, leg_mission(40.0, 2.0), connect=f"tcp:127.0.0.1:{port}", auto_start=True,
                            state_dir=state, operator_socket=state / "op.sock")

            async def main() -> tuple[float, float, float, float, float]:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(daemon.run())
                    try:
                        return await _measure(daemon, window_s)
                    finally:
                        daemon.stop()

            t0, t1, cpu, wcpu, rate = asyncio.run(main())
        records = read_flight_log(state / "logs").records
    sent = [r for r in records if r["kind"] == "sent" and t0 <= float(r["t_s"]) <= t1]
    timed = [r for r in sent if r["e2e_ms"] is not None]
    e2e = np.array([float(r["e2e_ms"]) for r in timed])
    stages = {k: np.array([float(r[f"{k}_ms"]) for r in timed if r.get(f"{k}_ms") is not None])
              for k in STAGES}
    span = t1 - t0
    return SceneResult(scene, rate, len(sent) / span, e2e, stages, cpu / span, wcpu / span, standalone)


def _stages(r: SceneResult) -> str:
    parts = [f"{np.percentile(v, 50):.1f} / {np.percentile(v, 99):.1f}" if len(v) else "-"
             for v in (r.stages_ms[k] for k in STAGES)]
    return ", ".join(parts) + " ms"


def _table(results: list[SceneResult]) -> str:
    rows = ["| scene | events/s | targets/s | e2e p50 | p90 | p99 | max | p50 / p99: to the estimate, to the step, "
            "step, to the wire | step p50 / standalone p50 | daemon CPU (main + estimator) |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        p50, p90, p99 = np.percentile(r.e2e_ms, [50, 90, 99]) if len(r.e2e_ms) else (np.nan,) * 3
        top = r.e2e_ms.max() if len(r.e2e_ms) else np.nan
        step = float(np.median(r.stages_ms["step"])) if len(r.stages_ms["step"]) else np.nan
        alone = float(np.median(r.standalone_ms))
        cores = r.daemon_cores + r.worker_cores
        rows.append(f"| {r.scene} | {r.events_per_s / 1e6:.2f} M | {r.targets_per_s:.0f} | {p50:.1f} ms | "
                    f"{p90:.1f} ms | {p99:.1f} ms | {top:.1f} ms | {_stages(r)} | "
                    f"{step:.2f} / {alone:.2f} ms = {step / alone:.2f}x | {cores:.2f} cores "
                    f"({r.daemon_cores:.2f} + {r.worker_cores:.2f}) |")
    if len(results) == 2 and all(len(r.e2e_ms) for r in results):
        ratio = np.percentile(results[1].e2e_ms, 99) / np.percentile(results[0].e2e_ms, 99)
        rows.append(f"\n{results[1].scene} / {results[0].scene} p99 latency: {ratio:.2f}x")
    return "\n".join(rows) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=16.0, help="recording length, s (the window is what "
                        "remains once the daemon streams)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scenes", default="indoor,outdoor",
                        help="comma-separated, of indoor, outdoor and fine (default indoor,outdoor)")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep each scene's flight log under DIR/<scene>")
    parser.add_argument("--no-append", action="store_true", help="print only, do not touch docs/benchmarks.md")
    parser.add_argument("--detector", choices=("pencil", "rules"), help="the estimator's detector (the config's)")
    args = parser.parse_args()
    results = []
    for scene in args.scenes.split(","):
        recording = _recording(scene, args.duration, args.seed)
        results.append(run_scene(scene, recording, args.duration, args.keep, args.detector))
        print(f"{scene}: {len(results[-1].e2e_ms)} targets timed", flush=True)
    table = _table(results)
    print(table)
    if not args.no_append:
        append_section("benchmarks.md", "End-to-end latency, newest event to SET_ATTITUDE_TARGET",
                       "Targets: p99 <= 10 ms, p50 <= 5 ms, >= 95 targets/s, the daemon (main + estimator) "
                       "<= 0.8 cores at 1.4 Mev/s, the step within 1.5x of the standalone NMPC. The "
                       "simulated vehicle runs beside it on the same cores. Detector: "
                       f"{args.detector or 'the config default'}.", table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
