"""`cableflight sim`: the whole system on one machine, through the real daemon.

The simulated ArduCopter runs as its own process (`cableflight sitl`, on a free loopback port, at the
mission's home), the daemon connects to it over MAVLink as it would to ArduPilot SITL, renders the camera
from the vehicle's published cable state, auto-starts, flies the mission and lands. Then the flight log is
turned into the report. Nothing here steers the flight: it only starts the parts and waits.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from cableflight.config import Config
from cableflight.daemon import Daemon
from cableflight.errors import CableflightError
from cableflight.logs import get_logger
from cableflight.mission.files import write_plan
from cableflight.mission.geodesy import geodetic_from_enu
from cableflight.mission.plan import (
    FRAME_GLOBAL_RELATIVE_ALT,
    NAV_LAND,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    Fence,
    Mission,
    MissionItem,
)
from cableflight.mission.states import FlightState
from cableflight.report import write_report
from cableflight.runtime.cpu import process_cpu_s
from cableflight.sim.plant import Plant, PlantState, plant_params_from_config
from cableflight.sim.recording import config_toml
from cableflight.sim.scenes import make_scene
from cableflight.sim.vehicle import SimulatedCopter

__all__ = ["DryRun", "dry_run_config", "square_mission", "stop_process"]

log = get_logger("cableflight.sim")
DEFAULT_HOME = (37.9755, 23.783, 150.0)  # NTUA's Zografou campus, where the paper flew
SITL_START_TIMEOUT_S = 30.0
# Unattended, a HOLD or FAILSAFE is the end too: only an operator brings the flight back from them.
END_STATES = frozenset({FlightState.DONE, FlightState.FAILSAFE, FlightState.HOLD})


def square_mission(home: tuple[float, float, float] = DEFAULT_HOME, side_m: float = 5.0,
                   height_m: float = 5.0) -> Mission:
    """Take off, fly a square of `side_m` at `height_m`, come back and land: the embedded default mission."""
    corners = [(0.0, 0.0), (side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]
    items = [MissionItem(1, FRAME_GLOBAL_RELATIVE_ALT, NAV_TAKEOFF, z=height_m)]
    for east, north in corners[1:]:
        lat, lon, _ = geodetic_from_enu(np.array([east, north, 0.0]), home)
        items.append(MissionItem(len(items) + 1, FRAME_GLOBAL_RELATIVE_ALT, NAV_WAYPOINT, x=float(lat), y=float(lon),
                                 z=height_m))
    items.append(MissionItem(len(items) + 1, FRAME_GLOBAL_RELATIVE_ALT, NAV_LAND))
    return Mission(home, tuple(items))


def leg_mission(east_m: float = 25.0, height_m: float = 4.0, fence: Fence | None = None,
                home: tuple[float, float, float] = DEFAULT_HOME) -> Mission:
    """Take off, one leg east, land: a flight that stays ACTIVE for a while (tests, benchmarks)."""
    lat, lon, _ = geodetic_from_enu(np.array([east_m, 0.0, 0.0]), home)
    items = (MissionItem(1, FRAME_GLOBAL_RELATIVE_ALT, NAV_TAKEOFF, z=height_m),
             MissionItem(2, FRAME_GLOBAL_RELATIVE_ALT, NAV_WAYPOINT, x=float(lat), y=float(lon), z=height_m),
             MissionItem(3, FRAME_GLOBAL_RELATIVE_ALT, NAV_LAND))
    return Mission(home, items, fence or Fence())


def patrol_mission(legs: int, leg_m: float = 15.0, height_m: float = 3.0,
                   home: tuple[float, float, float] = DEFAULT_HOME) -> Mission:
    """Take off, then to and fro along leg_m east of home `legs` times, then land (the soak's long flight)."""
    ends = [geodetic_from_enu(np.array([east, 0.0, 0.0]), home) for east in (leg_m, 0.0)]
    items = [MissionItem(1, FRAME_GLOBAL_RELATIVE_ALT, NAV_TAKEOFF, z=height_m)]
    for k in range(legs):
        lat, lon, _ = ends[k % 2]
        items.append(MissionItem(len(items) + 1, FRAME_GLOBAL_RELATIVE_ALT, NAV_WAYPOINT, x=float(lat), y=float(lon),
                                 z=height_m))
    items.append(MissionItem(len(items) + 1, FRAME_GLOBAL_RELATIVE_ALT, NAV_LAND))
    return Mission(home, tuple(items), Fence())


def dry_run_config() -> Config:
    """The built-in configuration of a dry run: the camera, cable and estimator of the indoor scene, whose
    accuracy the estimator's benchmark measures (a 1.7 m cable with a 4 cm load), on the default vehicle."""
    scene = make_scene("indoor", 1).config
    # A still cable gives no events: past 60 ms without a detection the Bezier's extrapolation runs away
    # (it is fitted, not a model), so the smoother's estimate lapses. Once the pendulum is the estimate it
    # carries on through a quiet cable (quiet_max_events) and, without events, for pendulum_coast_ms.
    estimator = scene.estimator.model_copy(update={"max_measurement_age_ms": 60.0})
    # 10 deg of tilt at most: a 1.7 m cable then follows 5 m legs swinging well inside the 30 deg limit.
    nmpc = Config().nmpc.model_copy(update={"max_tilt_rad": 0.17})
    # Here the simulated vehicle and camera share the cores with the daemon: a 1 ms solve is sometimes
    # descheduled for 10-20 ms. A 40 ms old answer still beats the fallback's (the horizon is 2 s).
    daemon = Config().daemon.model_copy(update={"nmpc_deadline_ms": 40.0, "source": "sim"})
    return Config(camera=scene.camera, mount=scene.mount, cable=scene.cable, estimator=estimator, nmpc=nmpc,
                  daemon=daemon)


def simulated_copter(config: Config, home: tuple[float, float, float], seed: int) -> SimulatedCopter:
    """The simulated ArduCopter carrying config's cable, in a 1 m/s breeze with 0.7 m/s gusts, on the ground
    (in this process: tests and benchmarks that reach into its faults)."""
    params = plant_params_from_config(config, (1.0, 0.0, 0.0), 0.7, hover_learns_load=True)
    return SimulatedCopter(Plant(params, PlantState.at_rest([0.0, 0.0, 0.0]), seed=seed), home, seed=seed,
                           position_ready_after_s=0.5)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL if it has not gone within timeout_s (a simulator must not outlive its run)."""
    proc.terminate()
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout_s)
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout_s)


def start_sitl(port: int, home: tuple[float, float, float], config_file: Path, log_path: Path,
               extra_args: tuple[str, ...] = ()) -> subprocess.Popen[bytes]:
    """`cableflight sitl` as its own process, returned once it listens on the port (its output to log_path)."""
    home_arg = ",".join(f"{v:.7f}" for v in home)
    cmd = [sys.executable, "-m", "cableflight", "--log-level", "warning", "sitl", "--port", str(port),
           "--home", home_arg, "--config", str(config_file), *extra_args]
    with log_path.open("wb") as log_file:  # the child keeps its own descriptor
        proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + SITL_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise CableflightError(f"the simulated vehicle exited at start (see {log_path})")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return proc
        time.sleep(0.1)
    proc.kill()
    raise CableflightError(f"the simulated vehicle did not listen on port {port} in {SITL_START_TIMEOUT_S:g} s")


class DryRun:
    """Start the simulated vehicle, run the daemon on it until the flight ends, write the report."""

    def __init__(self, config: Config, mission: Mission, out: Path, timeout_s: float = 300.0,
                 sitl_args: tuple[str, ...] = ()) -> None:
        daemon_cfg = config.daemon.model_copy(update={"source": "sim", "state_dir": str(out)})
        self.config = config.model_copy(update={"daemon": daemon_cfg})
        self.mission, self.out, self.timeout_s, self.sitl_args = mission, out, timeout_s, sitl_args
        self.port = free_port()

    def run(self) -> dict[str, Any]:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.toml").write_text(config_toml(self.config), encoding="utf-8")
        write_plan(self.mission, self.out / "mission.plan")
        sitl = start_sitl(self.port, self.mission.home, self.out / "config.toml", self.out / "sitl.log",
                          self.sitl_args)
        try:
            daemon, cpu = asyncio.run(self._fly(sitl.pid))
        finally:
            stop_process(sitl)
        # This flight's files only: a directory used before holds earlier flights' logs too, and a report
        # over all of them added their waypoints and mixed their errors into this one's.
        return write_report(daemon.flightlog.files, self.out / "report",
                            {"final_state": daemon.state.value, "cpu_cores": cpu})

    async def _fly(self, vehicle_pid: int) -> tuple[Daemon, dict[str, float | None]]:
        """Fly the mission; the daemon once it has stopped (its state and its flight log's files), and the
        cores each part used while the mission was flown (ACTIVE to its end)."""
        daemon = Daemon(self.config, self.mission, connect=f"tcp:127.0.0.1:{self.port}", auto_start=True,
                        state_dir=self.out, operator_socket=self.out / "operator.sock")
        first: tuple[float, dict[str, float | None]] | None = None
        last = first
        async with asyncio.TaskGroup() as tg:
            tg.create_task(daemon.run(), name="daemon")
            try:
                async with asyncio.timeout(self.timeout_s):
                    while daemon.state not in END_STATES:
                        await asyncio.sleep(0.1)
                        if daemon.state is FlightState.ACTIVE:
                            last = (time.monotonic(), _cpu_by_part(daemon, vehicle_pid))
                            first = first or last
            except TimeoutError:
                log.error("sim_timeout", state=daemon.state.value, timeout_s=self.timeout_s)
            finally:
                daemon.stop()
        return daemon, _cores(first, last)


def _cpu_by_part(daemon: Daemon, vehicle_pid: int) -> dict[str, float | None]:
    """CPU seconds so far: the daemon (its process, and its estimator worker) and the simulator (the
    rendering camera's process, the simulated vehicle's)."""
    camera = getattr(daemon.source, "camera", None)
    return {"daemon": time.process_time(), "estimator": process_cpu_s(daemon.worker.pid),
            "sim_camera": process_cpu_s(camera.pid if camera is not None else None),
            "sim_vehicle": process_cpu_s(vehicle_pid)}


def _cores(first: tuple[float, dict[str, float | None]] | None,
           last: tuple[float, dict[str, float | None]] | None) -> dict[str, float | None]:
    """Each part's CPU over the mission flown, in cores (None where it was not readable); with the
    totals of the daemon and of the simulator."""
    if first is None or last is None or last[0] <= first[0]:
        return {}
    span = last[0] - first[0]
    out: dict[str, float | None] = {}
    for part, end in last[1].items():
        start = first[1][part]
        out[part] = None if start is None or end is None else round((end - start) / span, 3)
    for total, parts in (("daemon_total", ("daemon", "estimator")), ("sim_total", ("sim_camera", "sim_vehicle"))):
        values = [out[p] for p in parts]
        out[total] = None if any(v is None for v in values) else round(sum(v for v in values if v is not None), 3)
    return out
