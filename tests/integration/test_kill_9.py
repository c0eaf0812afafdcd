"""`cableflight fly` killed with SIGKILL mid-flight: the flight log holds everything up to the last second, no
helper process outlives it, and the restarted daemon comes back without streaming until an operator says so.

The simulated ArduCopter runs in this process (its server on a thread) so the test sees what reached it; the
daemons are real `cableflight fly` processes, as systemd would run them.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from cableflight.flightlog import read_flight_log
from cableflight.mavlink.ardupilot import CopterMode
from cableflight.mission.files import write_plan
from cableflight.sim.dry_run import dry_run_config, leg_mission, simulated_copter
from cableflight.sim.recording import config_toml
from cableflight.sim.sitl_server import SitlServer
from tests.daemon.conftest import log_received

ROOT = Path(__file__).resolve().parents[2]


class Vehicle:
    """The simulated copter served on a thread, with the wall-clock time of each message it received."""

    def __init__(self) -> None:
        self.copter = simulated_copter(dry_run_config(), leg_mission(east_m=25.0, height_m=3.0).home, seed=5)
        self.received = log_received(self.copter, time.monotonic)
        self.server = SitlServer(self.copter, port=0)
        self._loop = asyncio.new_event_loop()
        self._stop = asyncio.Event()
        self._thread = threading.Thread(target=self._loop.run_until_complete, args=(self._serve(),), daemon=True)

    async def _serve(self) -> None:
        serving = asyncio.create_task(self.server.run())
        await self._stop.wait()
        serving.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await serving

    def __enter__(self) -> Vehicle:
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self.server.ready.is_set():
            assert time.monotonic() < deadline, "the simulated vehicle did not start"
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(5)
        self._loop.close()

    def targets_after(self, t: float) -> int:
        return sum(1 for when, kind in list(self.received) if when > t and kind == "SET_ATTITUDE_TARGET")


def _wait(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(0.1)


def _transitions(logs: Path) -> list[str]:
    if not logs.exists():
        return []
    return [str(r["to"]) for r in read_flight_log(logs).records if r["kind"] == "transition"]


def _children(pid: int) -> list[int]:
    with contextlib.suppress(FileNotFoundError):
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    return []


def _descendants(pid: int) -> list[int]:
    """Children and theirs: the estimator is the fork server's child, not the daemon's."""
    found = _children(pid)
    return found + [d for child in found for d in _descendants(child)]


def _running(pid: int, name: str) -> bool:
    with contextlib.suppress(FileNotFoundError):
        return name in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
    return False


@contextlib.contextmanager
def _daemon(config: Path, plan: Path, port: int, *extra: str) -> Iterator[subprocess.Popen[bytes]]:
    proc = subprocess.Popen([sys.executable, "-m", "cableflight", "--log-level", "warning", "fly", "--config",
                             str(config), "--connect", f"tcp:127.0.0.1:{port}", "--mission", str(plan), *extra],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_kill_9_mid_flight_loses_at_most_a_second_and_the_restart_does_not_stream(tmp_path: Path) -> None:
    state = tmp_path / "state"
    base = dry_run_config()
    daemon_cfg = base.daemon.model_copy(update={"state_dir": str(state), "operator_socket": str(tmp_path / "op.sock")})
    config = tmp_path / "config.toml"
    config.write_text(config_toml(base.model_copy(update={"daemon": daemon_cfg})), encoding="utf-8")
    plan = tmp_path / "leg.plan"
    write_plan(leg_mission(east_m=25.0, height_m=3.0), plan)
    logs = state / "logs"

    with Vehicle() as vehicle:
        with _daemon(config, plan, vehicle.server.bound_port, "--auto-start") as first:
            _wait(lambda: "active" in _transitions(logs), 60, "the first daemon flying")
            time.sleep(3.0)
            assert vehicle.targets_after(time.monotonic() - 1.0) > 20  # streaming, mid-leg
            helpers = _descendants(first.pid)
            assert any(_running(p, "forkserver") for p in helpers)  # the estimator's fork server ...
            assert len(helpers) >= 3  # ... the estimator it forked, and the camera
            killed_at = time.monotonic()
            os.kill(first.pid, signal.SIGKILL)
            first.wait(5)

        log = read_flight_log(logs)
        assert log.skipped_lines <= 1  # at most the one line the kill cut
        times = [float(r["t_s"]) for r in log.records]
        assert times[-1] >= killed_at - 1.0, f"the log ends {killed_at - times[-1]:.2f} s before the kill"
        telemetry = [float(r["t_s"]) for r in log.records if r["kind"] == "telemetry"]
        assert max(b - a for a, b in itertools.pairwise(telemetry)) < 1.0
        assert {"command", "estimate", "sent"} <= {r["kind"] for r in log.records}
        # Its helpers noticed: nothing renders or estimates for a dead daemon.
        _wait(lambda: not any(Path(f"/proc/{pid}").exists() for pid in helpers), 5, "the helpers to exit")

        assert vehicle.copter.mode == CopterMode.GUIDED and vehicle.copter.armed  # ArduPilot holds (GUID_TIMEOUT)
        files_before = set(logs.glob("flight-*.jsonl"))
        with _daemon(config, plan, vehicle.server.bound_port) as second:
            restarted_at = time.monotonic()
            new_log = lambda: sorted(set(logs.glob("flight-*.jsonl")) - files_before)  # noqa: E731
            _wait(lambda: bool(new_log()) and "connected" in _transitions(new_log()[0]), 30, "the restart connected")
            time.sleep(5.0)  # long enough for preflight and a would-be resume
            assert second.poll() is None
            moves = _transitions(new_log()[0])
            assert moves[0] == "connected" and not {"takeoff", "active"} & set(moves)
            assert vehicle.targets_after(restarted_at) == 0
            records = read_flight_log(new_log()[0]).records
            assert not [r for r in records if r["kind"] in ("command", "sent")]
