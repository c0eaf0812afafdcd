"""A fault campaign: the real daemon flown N times against the simulated ArduCopter, faults injected at random
times, each judged by what the README's failsafe table promises for it.

Usage:
    python tools/bench/faults.py [--flights 20] [--seed 1] [--json OUT] [--no-append]

Each flight is a patrol (take-off, legs to and fro, land) flown by the real daemon (its estimator worker,
the simulated camera's process, the NMPC, the MAVLink link) against the simulated ArduCopter served on
loopback in this process, where the faults go in where they happen:

    camera_unplug   the camera's process stops for 0.5-6 s (SimCameraFeed.unplug: a USB unplug and return)
    worker_kill     the estimator worker gets SIGKILL
    worker_hang     the estimator worker gets SIGSTOP for 0.2-4 s, then SIGCONT
    event_burst     for 1 s the camera delivers 10x its events (the extra ones spread over the sensor)
    link_loss       every frame both ways dropped for 0.5-5 s
    line_noise      200 ms of the vehicle's frames cut short, with bad CRCs, run into random bytes
    second_gcs      another ground station connects and switches the vehicle to LOITER
    nmpc_nonfinite  the NMPC's answer is NaN for 1-8 steps in a row
    nmpc_late       the NMPC's answer is past its deadline for 1-8 steps in a row
    battery_low     the pack drops to 24 % (the flight's last fault: it ends the mission)
    disk_full       the flight log's file system (a 64 MB tmpfs of its own) is filled for 1-5 s, then freed
    daemon_kill     the daemon itself gets SIGKILL (every fifth flight runs it as `cableflight fly`, its own
                    process, and restarts it 2 s later as systemd's Restart=on-failure, RestartSec=2 would)

The campaign also plays the operator: a flight in HOLD is resumed after 1 s; after FAILSAFE (and after a
restart) it asks for a new preflight and starts again once READY, as `cableflight ctl` would. Per fault:
injected, handled (the tier the README names was taken, and left when the fault was gone), the worst time
to react, targets the vehicle received where none may be (the daemon not ACTIVE for over 0.1 s, or the
vehicle out of GUIDED or disarmed for longer than a heartbeat and 0.2 s: the daemon hears of a mode only
from the 1 Hz heartbeat), the flight log lost at a kill (its last record against the kill), and how many of
the flights holding the fault completed their mission where the tier lets it. The table goes to
docs/reliability.md with the machine and the command.

The disk-full fault needs a file system of its own: the campaign re-runs itself in a private mount
namespace (`unshare --user --map-root-user --mount`) with the state directory on a 64 MB tmpfs; where that
is not allowed, disk_full is not drawn and the table says so.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import asyncio  # noqa: E402
import contextlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Awaitable, Callable  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402
from record import append_section  # noqa: E402

from cableflight.config import Config  # noqa: E402
from cableflight.control.nmpc import NmpcResult  # noqa: E402
from cableflight.daemon import Daemon  # noqa: E402
from cableflight.errors import CableflightError  # noqa: E402
from cableflight.flightlog import read_flight_log  # noqa: E402
from cableflight.mavlink.ardupilot import CopterMode  # noqa: E402
from cableflight.mission.files import write_plan  # noqa: E402
from cableflight.mission.plan import Mission  # noqa: E402
from cableflight.runtime.operator import send_command  # noqa: E402
from cableflight.sim.camera_source import SimCameraFeed  # noqa: E402
from cableflight.sim.dry_run import dry_run_config, patrol_mission, simulated_copter  # noqa: E402
from cableflight.sim.recording import config_toml  # noqa: E402
from cableflight.sim.sitl_server import SitlServer  # noqa: E402
from cableflight.sim.vehicle import SimulatedCopter  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
IN_PROCESS_FAULTS = ("camera_unplug", "worker_kill", "worker_hang", "event_burst", "link_loss", "line_noise",
                     "second_gcs", "nmpc_nonfinite", "nmpc_late", "disk_full", "battery_low")
WIRE_FAULTS = ("link_loss", "line_noise", "second_gcs")  # from outside the daemon: beside a daemon_kill
FAULTS = (*IN_PROCESS_FAULTS, "daemon_kill")
FAULTS_PER_FLIGHT = 2
KILL_EVERY = 5  # every fifth flight runs the daemon as its own process and kills it
RESTART_SEC = 2.0  # systemd/cableflight.service
GRACE_S = 0.1  # a target sent just before a transition arrives a little after it
HEARTBEAT_S = 1.0
TMPFS_MB = 64
TERMINAL = ("done",)


# ---------------------------------------------------------------------------------------- the record
@dataclass
class Injection:
    flight: int
    fault: str
    t_s: float  # monotonic, when it went in
    param: float  # its length in seconds, or its count of steps
    end_s: float = math.nan  # when the next fault went in, or the flight ended: the window to judge in
    handled: bool = False
    react_s: float | None = None
    forbidden: int = 0
    log_lost_s: float | None = None
    outcome: str = ""


@dataclass
class FlightResult:
    index: int
    kind: str  # "in-process" or "process"
    faults: list[str]
    completed: bool
    landed: bool
    final_state: str
    forbidden: int
    injections: list[Injection] = field(default_factory=list)


# ---------------------------------------------------------------------------------------- the vehicle
class Watched:
    """The simulated copter served here, with every attitude target it received and its mode over time,
    both on this machine's monotonic clock (the daemon's flight log runs on it too)."""

    def __init__(self, config: Config, mission: Mission, seed: int) -> None:
        self.copter: SimulatedCopter = simulated_copter(config, mission.home, seed=seed)
        self.server = SitlServer(self.copter, port=0)
        self.targets: list[float] = []
        self.modes: list[tuple[float, bool]] = [(time.monotonic(), False)]  # (since, GUIDED and armed)
        receive = self.copter.receive

        def logged(msg: Any) -> list[Any]:
            if msg.get_type() == "SET_ATTITUDE_TARGET" and not self.copter.faults.drop_probability:
                self.targets.append(time.monotonic())
            return receive(msg)

        self.copter.receive = logged  # type: ignore[method-assign]

    async def watch_modes(self) -> None:
        while True:
            guided = self.copter.mode == CopterMode.GUIDED and self.copter.armed
            if guided != self.modes[-1][1]:
                self.modes.append((time.monotonic(), guided))
            await asyncio.sleep(0.01)

    @property
    def port(self) -> int:
        return self.server.bound_port


# ---------------------------------------------------------------------------------------- the operator
class Operator:
    """`cableflight ctl` over the daemon's socket; it resumes a HOLD and restarts after a FAILSAFE."""

    def __init__(self, socket: Path) -> None:
        self.socket = socket

    async def status(self) -> dict[str, Any]:
        try:
            return await send_command(self.socket, "status", timeout_s=5.0)
        except CableflightError:
            return {"state": "unreachable"}

    async def state(self) -> str:
        return str((await self.status()).get("state"))

    async def until(self, states: tuple[str, ...], timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while (state := await self.state()) not in states:
            if time.monotonic() > deadline:
                return state
            await asyncio.sleep(0.1)
        return state

    async def recover(self, timeout_s: float = 60.0) -> str:
        """Back to ACTIVE as an operator would, or the state it stuck in."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = await self.state()
            if state in ("active", "returning", "landing", "done", "takeoff"):
                return state if state != "takeoff" else await self.until(("active",), 60.0)
            if state == "hold":
                await asyncio.sleep(1.0)
                await self._say("resume")
            elif state == "failsafe":
                await self._say("resume")
            elif state == "ready":
                await self._say("start")
            await asyncio.sleep(0.2)
        return await self.state()

    async def _say(self, command: str) -> None:
        with contextlib.suppress(CableflightError):
            await send_command(self.socket, command, timeout_s=5.0)


# ---------------------------------------------------------------------------------------- the faults
@dataclass
class Rig:
    vehicle: Watched
    config: Config
    daemon: Daemon | None  # None when the daemon is its own process
    state_dir: Path
    rng: np.random.Generator
    disk: Path | None  # the tmpfs holding the state directory, where disk_full can go in
    link_bad_before: int = 0


def _noise_events(events: np.ndarray, times: int, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """`times` x as many events as in the batch, spread over the sensor and the batch's span, merged in."""
    n = len(events) * (times - 1)
    extra = np.zeros(n, dtype=events.dtype)
    extra["t"] = rng.integers(int(events["t"][0]), int(events["t"][-1]) + 1, n)
    extra["x"] = rng.integers(0, width, n)
    extra["y"] = rng.integers(0, height, n)
    extra["p"] = rng.integers(0, 2, n)
    merged = np.concatenate([events, extra])
    return merged[np.argsort(merged["t"], kind="stable")]


async def camera_unplug(rig: Rig) -> float:
    assert rig.daemon is not None and isinstance(rig.daemon.source, SimCameraFeed)
    length = float(rig.rng.uniform(0.5, 6.0))
    rig.daemon.source.unplug(length)
    await asyncio.sleep(length)
    return length


def _worker_pid(rig: Rig) -> int:
    if rig.daemon is not None:
        process = rig.daemon.worker._process
        assert process is not None and process.pid is not None
        return int(process.pid)
    raise RuntimeError("the worker of a daemon in its own process is not drawn")


async def worker_kill(rig: Rig) -> float:
    os.kill(_worker_pid(rig), signal.SIGKILL)
    return 0.0


async def worker_hang(rig: Rig) -> float:
    length, pid = float(rig.rng.uniform(0.2, 4.0)), _worker_pid(rig)
    os.kill(pid, signal.SIGSTOP)
    try:
        await asyncio.sleep(length)
    finally:
        with contextlib.suppress(ProcessLookupError):  # restarted as hung meanwhile: that one is gone
            os.kill(pid, signal.SIGCONT)
    return length


async def event_burst(rig: Rig) -> float:
    """What the camera's process hands over carries ten times its events for a second (a lamp, a sun glint)."""
    assert rig.daemon is not None and isinstance(rig.daemon.source, SimCameraFeed)
    camera, cam = rig.daemon.source.camera, rig.config.camera
    read = camera.read

    def bursting() -> np.ndarray:
        events = read()
        return _noise_events(events, 10, cam.width, cam.height, rig.rng) if len(events) else events

    camera.read = bursting  # type: ignore[method-assign]
    try:
        await asyncio.sleep(1.0)
    finally:
        camera.read = read  # type: ignore[method-assign]
    return 1.0


async def link_loss(rig: Rig) -> float:
    length = float(rig.rng.uniform(0.5, 5.0))
    rig.vehicle.copter.faults.drop_probability = 1.0
    await asyncio.sleep(length)
    rig.vehicle.copter.faults.drop_probability = 0.0
    return length


async def line_noise(rig: Rig) -> float:
    if rig.daemon is not None:
        rig.link_bad_before = rig.daemon.ap.link.stats["bad"]
    rig.vehicle.copter.faults.line_noise_until_s = rig.vehicle.copter.now_s + 0.2
    await asyncio.sleep(0.3)
    return 0.2


async def second_gcs(rig: Rig) -> float:
    """Another ground station on the vehicle's port: a heartbeat, then SET_MODE LOITER, as QGC sends it."""
    reader, writer = await asyncio.open_connection("127.0.0.1", rig.vehicle.port)
    gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    writer.write(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(gcs))
    writer.write(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                              int(CopterMode.LOITER)).pack(gcs))
    await writer.drain()
    await asyncio.sleep(0.2)
    writer.close()
    with contextlib.suppress(ConnectionError):
        await writer.wait_closed()
    del reader
    return 0.0


def _bad_answers(rig: Rig, steps: int, late: bool) -> Callable[[], None]:
    """The next `steps` solves answer NaN (or take longer than the deadline), then the solver is itself again;
    returns what puts it back at once (a HOLD stops the solves before `steps` are spent)."""
    assert rig.daemon is not None
    loop = rig.daemon.control.loop
    solve = loop.nmpc.solve
    left = [steps]

    def spoiled(*args: Any) -> NmpcResult:
        result = solve(*args)
        left[0] -= 1
        if left[0] <= 0:
            loop.nmpc.solve = solve  # type: ignore[method-assign]
        if late:
            return NmpcResult(**{**asdict(result), "solve_time_s": loop.deadline_s + 0.001})
        return NmpcResult(**{**asdict(result), "u": np.full_like(result.u, np.nan)})

    loop.nmpc.solve = spoiled  # type: ignore[method-assign, assignment]
    return lambda: setattr(loop.nmpc, "solve", solve)


async def _spoiled_solves(rig: Rig, late: bool) -> float:
    steps = int(rig.rng.integers(1, 9))
    restore = _bad_answers(rig, steps, late)
    await asyncio.sleep(0.3)
    restore()
    return float(steps)


async def nmpc_nonfinite(rig: Rig) -> float:
    return await _spoiled_solves(rig, late=False)


async def nmpc_late(rig: Rig) -> float:
    return await _spoiled_solves(rig, late=True)


async def battery_low(rig: Rig) -> float:
    copter = rig.vehicle.copter
    copter.used_mAh = 0.76 * copter.params["BATT_CAPACITY"][0]
    await asyncio.sleep(1.0)
    return 0.0


async def disk_full(rig: Rig) -> float:
    assert rig.disk is not None
    length = float(rig.rng.uniform(1.0, 5.0))
    ballast = rig.disk / "ballast"
    with ballast.open("wb") as fh, contextlib.suppress(OSError):  # until the file system refuses
        chunk = b"\0" * (1 << 20)
        while True:
            fh.write(chunk)
            fh.flush()
    await asyncio.sleep(length)
    ballast.unlink()
    return length


async def daemon_kill(rig: Rig) -> float:
    raise RuntimeError("daemon_kill is the process flight's own step")


INJECT: dict[str, Callable[[Rig], Awaitable[float]]] = {
    "camera_unplug": camera_unplug, "worker_kill": worker_kill, "worker_hang": worker_hang,
    "event_burst": event_burst, "link_loss": link_loss, "line_noise": line_noise, "second_gcs": second_gcs,
    "nmpc_nonfinite": nmpc_nonfinite, "nmpc_late": nmpc_late, "battery_low": battery_low,
    "disk_full": disk_full, "daemon_kill": daemon_kill}


# ---------------------------------------------------------------------------------------- the flights
def _config(state_dir: Path) -> Config:
    base = dry_run_config()
    daemon = base.daemon.model_copy(update={"state_dir": str(state_dir), "operator_socket": str(state_dir / "op.sock")})
    return base.model_copy(update={"daemon": daemon})


def _mission(faults: list[str]) -> Mission:
    """Long enough for the faults, their recoveries and some flying after: about 12 s of legs per fault."""
    return patrol_mission(3 * len(faults) + 2, leg_m=10.0)


async def _between(rig: Rig, operator: Operator) -> bool:
    """A random pause in ACTIVE before the next fault; False if the flight is no longer ACTIVE."""
    await asyncio.sleep(float(rig.rng.uniform(2.0, 5.0)))
    return await operator.state() == "active"


async def _to_the_end(operator: Operator, timeout_s: float) -> str:
    """The operator sees the flight through: resumes what stops short, until DONE."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        state = await operator.recover(max(1.0, deadline - time.monotonic()))
        if state == "done":
            return state
        if state in ("returning", "landing"):
            state = await operator.until(("done", "hold", "failsafe"), max(1.0, deadline - time.monotonic()))
            if state == "done":
                return state
        await asyncio.sleep(0.5)
    return await operator.state()


async def fly_in_process(index: int, faults: list[str], rng: np.random.Generator, state_dir: Path,
                         disk: Path | None) -> tuple[list[Injection], Watched]:
    config = _config(state_dir)
    mission = _mission(faults)
    vehicle = Watched(config, mission, seed=index + 1)
    injections: list[Injection] = []
    async with asyncio.TaskGroup() as tg:
        serving = tg.create_task(vehicle.server.run())
        modes = tg.create_task(vehicle.watch_modes())
        await vehicle.server.ready.wait()
        daemon = Daemon(config, mission, connect=f"tcp:127.0.0.1:{vehicle.port}", auto_start=True,
                        state_dir=state_dir, operator_socket=state_dir / "op.sock")
        running = tg.create_task(daemon.run())
        operator = Operator(state_dir / "op.sock")
        rig = Rig(vehicle, config, daemon, state_dir, rng, disk)
        try:
            if await operator.until(("active",), 120.0) == "active":
                for fault in faults:
                    if not await _between(rig, operator):
                        break
                    injections.append(Injection(index, fault, time.monotonic(), 0.0))
                    injections[-1].param = await INJECT[fault](rig)
                    if fault == "line_noise":
                        injections[-1].outcome = f"{daemon.ap.link.stats['bad'] - rig.link_bad_before} bad frames"
                    await asyncio.sleep(2.0)  # the tiers act
                    await operator.recover()
                await _to_the_end(operator, 180.0)
        finally:
            daemon.stop()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(15.0):
                    await asyncio.shield(running)
            serving.cancel()
            modes.cancel()
    return injections, vehicle


async def fly_as_process(index: int, faults: list[str], rng: np.random.Generator, state_dir: Path,
                         disk: Path | None) -> tuple[list[Injection], Watched]:
    """`cableflight fly` as systemd runs it, killed with SIGKILL mid-flight and restarted RestartSec later."""
    config = _config(state_dir)
    mission = _mission(faults)
    config_file, plan = state_dir / "config.toml", state_dir / "patrol.plan"
    config_file.write_text(config_toml(config), encoding="utf-8")
    write_plan(mission, plan)
    vehicle = Watched(config, mission, seed=index + 1)
    injections: list[Injection] = []

    async def start(*extra: str) -> asyncio.subprocess.Process:
        return await asyncio.create_subprocess_exec(
            sys.executable, "-m", "cableflight", "--log-level", "warning", "fly", "--config", str(config_file),
            "--connect", f"tcp:127.0.0.1:{vehicle.port}", "--mission", str(plan), *extra, cwd=ROOT,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    async with asyncio.TaskGroup() as tg:
        serving = tg.create_task(vehicle.server.run())
        modes = tg.create_task(vehicle.watch_modes())
        await vehicle.server.ready.wait()
        proc = await start("--auto-start")
        operator = Operator(state_dir / "op.sock")
        rig = Rig(vehicle, config, None, state_dir, rng, disk)
        try:
            if await operator.until(("active",), 120.0) == "active":
                for fault in faults:
                    if not await _between(rig, operator):
                        break
                    injection = Injection(index, fault, time.monotonic(), 0.0)
                    injections.append(injection)
                    if fault == "daemon_kill":
                        proc.kill()
                        await proc.wait()
                        await asyncio.sleep(RESTART_SEC)
                        proc = await start()
                    else:
                        injection.param = await INJECT[fault](rig)
                    await asyncio.sleep(2.0)
                    await operator.recover()
                await _to_the_end(operator, 180.0)
        finally:
            if proc.returncode is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    async with asyncio.timeout(15.0):
                        await proc.wait()
                except TimeoutError:
                    proc.kill()
                    await proc.wait()
            serving.cancel()
            modes.cancel()
    return injections, vehicle


# ---------------------------------------------------------------------------------------- the verdicts
@dataclass
class Log:
    records: list[dict[str, Any]]

    def kind(self, kind: str, start: float = -math.inf, end: float = math.inf) -> list[dict[str, Any]]:
        return [r for r in self.records if r["kind"] == kind and start <= float(r["t_s"]) < end]

    def transitions(self, start: float, end: float, to: str | None = None) -> list[dict[str, Any]]:
        return [r for r in self.kind("transition", start, end) if to is None or r["to"] == to]


def _read(state_dir: Path) -> Log:
    logs = state_dir / "logs"
    records = read_flight_log(logs).records if logs.exists() else []
    return Log(sorted(records, key=lambda r: float(r["t_s"])))


def _streaming_spans(log: Log, kills: list[float], end: float) -> list[tuple[float, float]]:
    """When the daemon was ACTIVE, from its own transitions (a kill ends a span)."""
    spans, since = [], None
    events = [(float(r["t_s"]), r["to"]) for r in log.kind("transition")] + [(t, "killed") for t in kills]
    for t, to in sorted(events):
        if to == "active" and since is None:
            since = t
        elif to != "active" and since is not None:
            spans.append((since, t))
            since = None
    if since is not None:
        spans.append((since, end))
    return spans


def _forbidden(targets: list[float], spans: list[tuple[float, float]], modes: list[tuple[float, bool]]) -> list[float]:
    """Targets the vehicle received where none may be."""
    bad = []
    for t in targets:
        active = any(a <= t <= b + GRACE_S for a, b in spans)
        since, guided = next(((s, g) for s, g in reversed(modes) if s <= t), (-math.inf, False))
        if not active or (not guided and t - since > HEARTBEAT_S + 0.2):
            bad.append(t)
    return bad


def _max_tier(log: Log, start: float, end: float) -> tuple[str, float | None]:
    order = ["NOMINAL", "PREDICT", "NO_SWING_FEEDBACK", "HOLD", "RETURN", "LAND", "LINK_LOST"]
    verdicts = log.kind("verdict", start, end)
    worst = max((str(v["tier"]) for v in verdicts), key=order.index, default="NOMINAL")
    first = next((float(v["t_s"]) - start for v in verdicts if v["tier"] != "NOMINAL"), None)
    return worst, first


def _estimate_outage(log: Log, start: float, end: float) -> float:
    """The longest time without a valid estimate in the window (counted from the last one before it)."""
    valid = [float(r["t_s"]) for r in log.kind("estimate", start - 5.0, end) if r["valid"]]
    before = [t for t in valid if t < start]
    times = ([before[-1]] if before else [start]) + [t for t in valid if t >= start] + [end]
    return float(max(np.diff(times))) if len(times) > 1 else end - start


def _ladder(log: Log, inj: Injection, limits: Any) -> None:
    """The estimate's tiers: the worst tier must be the one the outage called for. Judged while the fault
    lasts and for the hold time and 2 s after: a flight's last fault must not count the landing, where the
    cable lies on the ground and no estimate is valid, as its outage."""
    hold_s, no_swing_s = limits.hold_after_s, limits.no_swing_feedback_after_s
    end = min(inj.end_s, inj.t_s + inj.param + hold_s + 2.0)
    outage = _estimate_outage(log, inj.t_s, end)
    worst, first = _max_tier(log, inj.t_s, end)
    held = bool(log.transitions(inj.t_s, end, "hold"))
    # An unplugged camera or a dead worker is known at once (NO_SWING_FEEDBACK); a hung worker only by its
    # estimates' age until its heartbeat is WORKER_STALL_S (2 s) old.
    camera_or_worker_down = inj.fault in ("camera_unplug", "worker_kill")
    needs_hold = outage > hold_s + 0.2
    may_hold = outage > hold_s - 0.2
    needs_feedback_tier = outage > no_swing_s + 0.1 or (camera_or_worker_down and outage > 0.3)
    ok = (held or not needs_hold) and (may_hold or not held)
    if needs_feedback_tier:
        ok = ok and worst in ("NO_SWING_FEEDBACK", "HOLD")
    inj.handled, inj.react_s = ok, first
    inj.outcome = f"no estimate for {outage:.2f} s; worst tier {worst}{', HOLD' if held else ''}"


def _judge_link_loss(log: Log, inj: Injection, limits: Any) -> None:
    # The link task's LinkDown says "link lost"; the health check's LINK_LOST verdict, often first, "autopilot
    # silent for 3.0 s".
    lost = [r for r in log.transitions(inj.t_s, inj.end_s, "failsafe")
            if "link lost" in str(r["reason"]) or "autopilot silent" in str(r["reason"])]
    timeout = limits.link_timeout_s
    inj.react_s = float(lost[0]["t_s"]) - inj.t_s if lost else None
    if inj.param > timeout + 0.3:
        inj.handled = bool(lost)
    else:
        inj.handled = not lost if inj.param < timeout - 0.3 else True
    inj.outcome = f"{inj.param:.1f} s silent: {'FAILSAFE' if lost else 'no transition'}"


def _judge_line_noise(log: Log, inj: Injection, limits: Any) -> None:
    left = [r for r in log.transitions(inj.t_s, inj.t_s + 2.0) if r["frm"] == "active"]
    inj.handled = not left
    left_why = f"; left ACTIVE: {left[0]['reason']}" if left else ""
    inj.outcome = (inj.outcome or "the daemon in its own process") + left_why


def _judge_second_gcs(log: Log, inj: Injection, limits: Any) -> None:
    took = [r for r in log.transitions(inj.t_s, inj.end_s, "failsafe") if "pilot took over" in str(r["reason"])]
    inj.react_s = float(took[0]["t_s"]) - inj.t_s if took else None
    inj.handled = inj.react_s is not None and inj.react_s <= HEARTBEAT_S + 0.5
    inj.outcome = str(took[0]["reason"]) if took else "no FAILSAFE"


def _judge_nmpc(log: Log, inj: Injection, limits: Any) -> None:
    # The spoiled solves last at most the injection's 0.3 s; a late solve of the machine's own afterwards is
    # not the fault's.
    window = inj.t_s + 0.8
    fallback = [c for c in log.kind("command", inj.t_s, window) if c["source"] == "fallback"]
    held = [r for r in log.transitions(inj.t_s, window, "hold") if "NMPC failed" in str(r["reason"])]
    steps, limit = int(inj.param), limits.max_nmpc_failures
    inj.react_s = float(fallback[0]["t_s"]) - inj.t_s if fallback else None
    # Every bad answer replaced by the fallback's, until the limit's HOLD stops the solves.
    inj.handled = len(fallback) == min(steps, limit) and bool(held) == (steps >= limit)
    inj.outcome = f"{steps} bad: {len(fallback)} fallback commands{', HOLD' if held else ''}"


def _judge_battery(log: Log, inj: Injection, limits: Any) -> None:
    home = log.transitions(inj.t_s, inj.end_s, "returning")
    inj.react_s = float(home[0]["t_s"]) - inj.t_s if home else None
    landed = bool(log.transitions(inj.t_s, inj.end_s, "done"))
    inj.handled = bool(home) and landed
    inj.outcome = "RTL, landed" if inj.handled else f"returning {bool(home)}, landed {landed}"


def _judge_disk_full(log: Log, inj: Injection, limits: Any) -> None:
    freed = inj.t_s + inj.param
    gaps = log.kind("log_gap", inj.t_s, inj.end_s)
    left = [r for r in log.transitions(inj.t_s, freed + 2.0) if r["frm"] == "active"]
    inj.react_s = float(gaps[0]["t_s"]) - freed if gaps else None  # logging again after the space returned
    inj.handled = inj.react_s is not None and inj.react_s <= 1.5 and not left
    flight = "went on" if not left else f"left ACTIVE: {left[0]['reason']}"
    inj.outcome = (f"{gaps[0]['lost']} records lost over {inj.param:.1f} s full; flight {flight}" if gaps
                   else "no log_gap")


def _judge_daemon_kill(log: Log, inj: Injection, limits: Any) -> None:
    before = [float(r["t_s"]) for r in log.records if float(r["t_s"]) < inj.t_s]
    inj.log_lost_s = inj.t_s - before[-1] if before else None
    restarted = log.transitions(inj.t_s, inj.end_s, "connected")
    inj.react_s = float(restarted[0]["t_s"]) - inj.t_s if restarted else None
    active = log.transitions(inj.t_s, inj.end_s, "active")
    started = [r for r in log.transitions(inj.t_s, inj.end_s, "takeoff") if "operator" in str(r["reason"])]
    streamed_unasked = bool(active) and not started
    inj.handled = (inj.react_s is not None and not streamed_unasked and inj.log_lost_s is not None
                   and inj.log_lost_s <= 0.5)
    inj.outcome = (f"log ends {inj.log_lost_s:.2f} s before the kill; CONNECTED again {inj.react_s:.1f} s after it"
                   if inj.react_s is not None and inj.log_lost_s is not None else "not restarted")


def _judge_estimates(log: Log, inj: Injection, limits: Any) -> None:
    _ladder(log, inj, limits)
    if inj.fault == "event_burst":
        inj.handled = inj.handled and not log.transitions(inj.t_s, inj.end_s, "hold")


JUDGES: dict[str, Callable[[Log, Injection, Any], None]] = {
    "camera_unplug": _judge_estimates, "worker_kill": _judge_estimates, "worker_hang": _judge_estimates,
    "event_burst": _judge_estimates, "link_loss": _judge_link_loss, "line_noise": _judge_line_noise,
    "second_gcs": _judge_second_gcs, "nmpc_nonfinite": _judge_nmpc, "nmpc_late": _judge_nmpc,
    "battery_low": _judge_battery, "disk_full": _judge_disk_full, "daemon_kill": _judge_daemon_kill}


def _result(index: int, kind: str, faults: list[str], injections: list[Injection], watched: Watched,
            state_dir: Path, limits: Any) -> FlightResult:
    log = _read(state_dir)
    end = time.monotonic()
    for a, b in zip(injections, [*injections[1:], None], strict=True):
        a.end_s = b.t_s if b is not None else end
    kills = [i.t_s for i in injections if i.fault == "daemon_kill"]
    spans = _streaming_spans(log, kills, end)
    bad = _forbidden(watched.targets, spans, watched.modes)
    for inj in injections:
        JUDGES[inj.fault](log, inj, limits)
        inj.forbidden = sum(1 for t in bad if inj.t_s <= t < inj.end_s)
    transitions = log.kind("transition")
    completed = any("mission complete" in str(r["reason"]) for r in transitions)
    return FlightResult(index, kind, faults, completed, any(r["to"] == "done" for r in transitions),
                        str(transitions[-1]["to"]) if transitions else "none", len(bad), injections)


def rejudge(results_json: Path, kept: Path, limits: Any) -> list[FlightResult]:
    """A campaign's results judged again from its --json and its --keep logs, when a judge's rule is mended
    without flying again; which targets were forbidden stays the flights' own verdict."""
    results = []
    for raw in json.loads(results_json.read_text(encoding="utf-8")):
        injections = [Injection(**i) for i in raw.pop("injections")]
        flight = FlightResult(**raw, injections=injections)
        log = _read(kept / f"flight-{flight.index:02d}")
        for inj in injections:
            JUDGES[inj.fault](log, inj, limits)
        results.append(flight)
    return results


# ---------------------------------------------------------------------------------------- the campaign
def draw_flights(count: int, seed: int, disk_full_possible: bool,
                 only: tuple[str, ...] = FAULTS) -> list[tuple[str, list[str]]]:
    """Every fault about equally often: a shuffled deck of the in-process faults, two a flight (battery last,
    it ends the mission); every fifth flight a daemon kill beside a wire fault."""
    rng = np.random.default_rng(seed)
    pool = [f for f in IN_PROCESS_FAULTS if (disk_full_possible or f != "disk_full") and f in only]
    deck: list[str] = []
    flights: list[tuple[str, list[str]]] = []
    for i in range(count):
        if "daemon_kill" in only and (i % KILL_EVERY == KILL_EVERY - 1 or not pool):
            wire = str(rng.choice(WIRE_FAULTS))
            flights.append(("process", ["daemon_kill", wire] if rng.random() < 0.5 else [wire, "daemon_kill"]))
            continue
        drawn: list[str] = []
        while len(drawn) < FAULTS_PER_FLIGHT:
            if not deck:
                deck = [str(f) for f in rng.permutation(pool)]
            fault = deck.pop()
            if fault not in drawn or len(pool) == 1:
                drawn.append(fault)
        drawn.sort(key=lambda f: f == "battery_low")
        flights.append(("in-process", drawn))
    return flights


def _summary(flights: list[FlightResult], disk_full_possible: bool) -> tuple[str, bool]:
    rows = ["| fault | injected | handled | worst reaction | forbidden targets | log lost at a kill | "
            "missions completed (where the tier lets it) |", "|---|---|---|---|---|---|---|"]
    everything_ok = True
    for fault in FAULTS:
        injected = [i for f in flights for i in f.injections if i.fault == fault]
        if not injected:
            no_disk = fault == "disk_full" and not disk_full_possible
            why = "not drawn" + (": no private mount namespace here" if no_disk else "")
            rows.append(f"| {fault} | 0 | {why} | | | | |")
            continue
        handled = sum(i.handled for i in injected)
        reacts = [i.react_s for i in injected if i.react_s is not None]
        forbidden = sum(i.forbidden for i in injected)
        lost = [i.log_lost_s for i in injected if i.log_lost_s is not None]
        with_fault = [f for f in flights if fault in [i.fault for i in f.injections]]
        lets = [f for f in with_fault if "battery_low" not in f.faults]
        done = sum(f.completed for f in lets)
        rows.append(f"| {fault} | {len(injected)} | {handled} | {max(reacts):.2f} s |" if reacts else
                    f"| {fault} | {len(injected)} | {handled} | - |")
        rows[-1] += (f" {forbidden} | {max(lost):.2f} s |" if lost else f" {forbidden} | - |")
        rows[-1] += (f" {done} of {len(lets)} |" if lets else " - (the tier lands the vehicle) |")
        everything_ok &= handled == len(injected) and forbidden == 0 and all(x <= 0.5 for x in lost)
        everything_ok &= done == len(lets)
    total_forbidden = sum(f.forbidden for f in flights)
    rows.append(f"| all | {sum(len(f.injections) for f in flights)} | "
                f"{sum(i.handled for f in flights for i in f.injections)} | | {total_forbidden} | | "
                f"{sum(f.completed for f in flights if 'battery_low' not in f.faults)} of "
                f"{sum(1 for f in flights if 'battery_low' not in f.faults)} |")
    return "\n".join(rows) + "\n", everything_ok and total_forbidden == 0


def _in_namespace() -> bool:
    return os.environ.get("CABLEFLIGHT_FAULTS_NS") == "1"


def _reexec_in_namespace() -> int | None:
    """Run this campaign again in a private mount namespace (for a tmpfs of its own), or None if not allowed."""
    unshare = shutil.which("unshare")
    if unshare is None:
        return None
    probe = subprocess.run([unshare, "--user", "--map-root-user", "--mount", "true"], check=False, capture_output=True)
    if probe.returncode != 0:
        return None
    env = {**os.environ, "CABLEFLIGHT_FAULTS_NS": "1"}
    return int(subprocess.call([unshare, "--user", "--map-root-user", "--mount", sys.executable, *sys.argv], env=env))


def _mount_tmpfs(path: Path) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_MB}m", "tmpfs", str(path)],
                          check=False, capture_output=True).returncode == 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--flights", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--faults", default=",".join(FAULTS), metavar="LIST",
                        help="comma-separated: draw only these (default all)")
    parser.add_argument("--json", type=Path, metavar="OUT", help="every injection, as JSON")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="copy each flight's logs here")
    parser.add_argument("--rejudge", type=Path, metavar="JSON", help="judge a campaign's --json and --keep DIR "
                        "again, flying nothing")
    parser.add_argument("--no-append", action="store_true", help="print only, do not touch docs/reliability.md")
    args = parser.parse_args()
    if args.flights < 1:
        parser.error(f"--flights must be at least 1, not {args.flights}")
    only = tuple(f for f in args.faults.split(",") if f)
    if unknown := [f for f in only if f not in FAULTS]:
        parser.error(f"--faults: unknown {', '.join(unknown)} (known: {', '.join(FAULTS)})")
    limits = dry_run_config().failsafe
    if args.rejudge:
        if not args.keep:
            parser.error("--rejudge needs --keep DIR, the campaign's kept logs")
        judged = rejudge(args.rejudge, args.keep, limits)
        return _report(args, judged, any(i.fault == "disk_full" for r in judged for i in r.injections))
    if not _in_namespace() and (code := _reexec_in_namespace()) is not None:
        return code
    results: list[FlightResult] = []
    with tempfile.TemporaryDirectory() as tmp:
        disk = Path(tmp) / "disk"
        disk_full_possible = _in_namespace() and _mount_tmpfs(disk)
        plan = draw_flights(args.flights, args.seed, disk_full_possible, only)
        try:
            for index, (kind, faults) in enumerate(plan):
                state_dir = (disk if disk_full_possible else Path(tmp)) / f"flight-{index:02d}"
                state_dir.mkdir(parents=True)
                rng = np.random.default_rng((args.seed, index))
                fly = fly_in_process if kind == "in-process" else fly_as_process
                started = time.monotonic()
                on_disk = disk if disk_full_possible else None
                injections, watched = asyncio.run(fly(index, faults, rng, state_dir, on_disk))
                result = _result(index, kind, faults, injections, watched, state_dir, limits)
                results.append(result)
                print(f"flight {index:2d} {kind:10s} {time.monotonic() - started:5.0f} s  "
                      f"{'completed' if result.completed else result.final_state:9s} forbidden {result.forbidden}  " +
                      "; ".join(f"{i.fault}({i.param:.1f}) {'ok' if i.handled else 'NOT HANDLED'}: {i.outcome}"
                                for i in injections), flush=True)
                if args.keep:
                    shutil.copytree(state_dir / "logs", args.keep / state_dir.name / "logs", dirs_exist_ok=True)
                shutil.rmtree(state_dir / "logs", ignore_errors=True)
        finally:
            if disk_full_possible:
                subprocess.run(["umount", str(disk)], check=False, capture_output=True)
    return _report(args, results, disk_full_possible)


def _report(args: argparse.Namespace, results: list[FlightResult], disk_full_possible: bool) -> int:
    table, ok = _summary(results, disk_full_possible)
    print(table)
    if args.json and not args.rejudge:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=1), encoding="utf-8")
    if not args.no_append:
        append_section("reliability.md", "Fault campaign",
                       f"{len(results)} flights (seed {args.seed}), {FAULTS_PER_FLIGHT} faults a flight at random "
                       f"times, every {KILL_EVERY}th flight the daemon as its own process, killed and restarted; "
                       "the operator resumes a HOLD and restarts after a FAILSAFE.", table)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
