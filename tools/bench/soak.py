"""A soak: the real daemon under a 3 Mev/s fine-texture recording, looped, against the simulated ArduCopter,
for half an hour: memory, queues, the control rate and the flight log's rotation sampled throughout.

Usage:
    python tools/bench/soak.py [--minutes 30] [--sample-s 10] [--log-max-mb 2] [--log-keep-mb 8]
                               [--json OUT] [--no-append]

The recording is latency.py's fine scene (the outdoor flight at 12 m over ground textured to the pixel,
thinned to 3 Mev/s, 10 s), replayed in real time with [daemon] replay_loop as the daemon's event source;
the daemon (estimator worker process, NMPC, MAVLink link) flies `cableflight sitl` (its own process)
back and forth along a 15 m patrol until the time is up. Every --sample-s: the resident memory of the
daemon's process and of its estimator worker (/proc), the filled share of each of the daemon's bounded
queues (the vehicle's commands, the link's frames), the attitude targets sent in the last interval, and
the flight log directory's size against its rotation (log_max_mb) and retention (log_keep_mb), set small
so that both act many times. The verdicts: RSS growth from the first sample after warm-up (the first
tenth of the run) to the last under 5 %, every queue below its bound, >= 50 targets/s in every interval
while streaming, the log directory never past log_keep_mb plus one file. The table goes to
docs/reliability.md with the machine and the command.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

from latency import _config, _recording, _vehicle, until_streaming  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402
from record import append_section  # noqa: E402

from cableflight.daemon import Daemon  # noqa: E402
from cableflight.mavlink.autopilot import Autopilot  # noqa: E402
from cableflight.mission.plan import Mission  # noqa: E402
from cableflight.mission.states import FlightState  # noqa: E402
from cableflight.sim.dry_run import free_port, patrol_mission  # noqa: E402
from cableflight.sim.recording import config_toml  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")
MIN_TARGETS_PER_S = 50.0
MAH_PER_MINUTE = 1000  # the simulated copter's draw on patrol, with a margin (16 Ah: 24 minutes to 24 %)
MAX_RSS_GROWTH = 0.05


@dataclass
class Sample:
    t_s: float  # since the daemon began to stream
    state: str
    daemon_rss_mb: float
    worker_rss_mb: float
    targets_per_s: float  # in the interval ending here
    commands_queue: float  # filled share of its bound
    link_queue: float
    logs_mb: float
    laps: int


def patrol(minutes: float) -> Mission:
    """More legs of a 15 m patrol than the soak can fly (a leg takes 8 s or more; twice that many)."""
    return patrol_mission(int(minutes * 60 / 4) + 10)


async def _battery_for(port: int, minutes: float) -> None:
    """A pack for the soak: the simulated copter's 16 Ah lasted 24 minutes of patrol before the daemon's
    battery tier (rightly) took it home. BATT_CAPACITY set as a ground station would, before the daemon
    connects."""
    ap = Autopilot(f"tcp:127.0.0.1:{port}")
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(ap.run())
        async with asyncio.timeout(60):
            await ap.configured.wait()
            await ap.commander.set_param("BATT_CAPACITY", MAH_PER_MINUTE * (minutes + 10), mav.MAV_PARAM_TYPE_INT32)
        task.cancel()


def _rss_mb(pid: int) -> float:
    pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    return pages * PAGE / 2**20


def _dir_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20 if path.exists() else 0.0


def _filled(queue: asyncio.Queue[object]) -> float:
    return queue.qsize() / queue.maxsize if queue.maxsize else float("inf")


async def _soak(daemon: Daemon, minutes: float, sample_s: float, logs: Path) -> list[Sample]:
    await until_streaming(daemon, 120.0)
    worker = daemon.worker._process
    assert worker is not None and worker.pid is not None
    started = time.monotonic()
    samples: list[Sample] = []
    sent0 = daemon.ap.link.stats["sent"]
    while time.monotonic() - started < minutes * 60:
        await asyncio.sleep(sample_s)
        sent = daemon.ap.link.stats["sent"]
        source = daemon.source.describe()
        samples.append(Sample(
            round(time.monotonic() - started, 1), daemon.state.value, _rss_mb(os.getpid()), _rss_mb(worker.pid),
            # Every frame the daemon sends is counted; at 100 targets/s the heartbeat and requests are noise.
            (sent - sent0) / sample_s, _filled(daemon.vehicle.commands), _filled(daemon.ap.link._queue),
            _dir_mb(logs), int(str(source.get("laps", 0)))))
        sent0 = sent
        s = samples[-1]
        print(f"{s.t_s:7.0f} s {s.state:7s} rss {s.daemon_rss_mb:6.1f} + {s.worker_rss_mb:6.1f} MB  "
              f"{s.targets_per_s:5.1f} frames/s  queues {s.commands_queue:.2f} {s.link_queue:.2f}  "
              f"logs {s.logs_mb:5.1f} MB  laps {s.laps}", flush=True)
        if daemon.state is not FlightState.ACTIVE:
            print(f"the daemon left ACTIVE: {daemon.state.value} ({daemon.verdict.reason})", flush=True)
            break
    return samples


def _verdicts(samples: list[Sample], log_max_mb: float, log_keep_mb: float) -> list[tuple[str, str, bool]]:
    warm = samples[max(len(samples) // 10, 1) - 1]
    last = samples[-1]
    growth_d = last.daemon_rss_mb / warm.daemon_rss_mb - 1
    growth_w = last.worker_rss_mb / warm.worker_rss_mb - 1
    streaming = [s for s in samples if s.state == "active"]
    slowest = min((s.targets_per_s for s in streaming), default=0.0)
    queue = max(max(s.commands_queue, s.link_queue) for s in samples)
    logs = max(s.logs_mb for s in samples)
    return [
        ("daemon RSS growth after warm-up", f"{100 * growth_d:+.1f} % ({warm.daemon_rss_mb:.0f} -> "
         f"{last.daemon_rss_mb:.0f} MB)", growth_d < MAX_RSS_GROWTH),
        ("estimator worker RSS growth", f"{100 * growth_w:+.1f} % ({warm.worker_rss_mb:.0f} -> "
         f"{last.worker_rss_mb:.0f} MB)", growth_w < MAX_RSS_GROWTH),
        ("fullest queue (share of its bound)", f"{queue:.2f}", queue < 1.0),
        ("slowest interval while streaming", f"{slowest:.1f} frames/s", slowest >= MIN_TARGETS_PER_S),
        ("flight logs on disk at most", f"{logs:.1f} MB (keep {log_keep_mb:g} + one file of {log_max_mb:g})",
         logs <= log_keep_mb + log_max_mb),
        ("streamed throughout", f"{len(streaming)} of {len(samples)} samples ACTIVE, {last.laps} laps of the file",
         len(streaming) == len(samples)),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--sample-s", type=float, default=10.0)
    parser.add_argument("--log-max-mb", type=int, default=2, help="flight log rotation size, small to rotate often")
    parser.add_argument("--log-keep-mb", type=int, default=8, help="flight log retention")
    parser.add_argument("--json", type=Path, metavar="OUT", help="every sample, as JSON")
    parser.add_argument("--no-append", action="store_true", help="print only, do not touch docs/reliability.md")
    args = parser.parse_args()
    recording = _recording("fine", 10.0, 1)
    with tempfile.TemporaryDirectory() as tmp:
        state = Path(tmp)
        config = _config(recording, state)
        daemon_cfg = config.daemon.model_copy(update={"replay_loop": True, "log_max_mb": args.log_max_mb,
                                                      "log_keep_mb": args.log_keep_mb})
        config = config.model_copy(update={"daemon": daemon_cfg})
        config_file = state / "config.toml"
        config_file.write_text(config_toml(config), encoding="utf-8")
        port = free_port()
        with _vehicle(config_file, port):
            asyncio.run(_battery_for(port, args.minutes))
            daemon = Daemon(config, patrol(args.minutes), connect=f"tcp:127.0.0.1:{port}", auto_start=True,
                            state_dir=state, operator_socket=state / "op.sock")

            async def run() -> list[Sample]:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(daemon.run())
                    try:
                        return await _soak(daemon, args.minutes, args.sample_s, state / "logs")
                    finally:
                        daemon.stop()

            samples = asyncio.run(run())
    verdicts = _verdicts(samples, args.log_max_mb, args.log_keep_mb)
    table = "\n".join(["| check | measured | within |", "|---|---|---|",
                       *(f"| {name} | {value} | {'yes' if ok else 'NO'} |" for name, value, ok in verdicts)]) + "\n"
    print(table)
    if args.json:
        args.json.write_text(json.dumps([asdict(s) for s in samples], indent=1), encoding="utf-8")
    if not args.no_append:
        append_section("reliability.md", "Soak, the daemon under a looped 3 Mev/s recording",
                       f"{samples[-1].t_s / 60:.1f} of {args.minutes:g} minutes against the simulated copter, "
                       f"sampled every {args.sample_s:g} s; "
                       "frames/s counts every frame the daemon sent (attitude targets, and a heartbeat a "
                       "second).", table)
    return 0 if all(ok for _, _, ok in verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())
