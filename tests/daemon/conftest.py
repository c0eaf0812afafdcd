"""The real daemon flying the simulated ArduCopter over loopback MAVLink, with the simulated camera.

One event loop holds the simulated vehicle's server and the daemon (the camera and the estimator are the
daemon's own processes). Faults go in where they would happen: the vehicle's wire and battery, the camera
process, the estimator process, the pilot's mode switch.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cableflight.app import Daemon
from cableflight.config import Config
from cableflight.flightlog import read_flight_log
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
from cableflight.sim.dry_run import DEFAULT_HOME, dry_run_config
from cableflight.sim.plant import Plant, PlantState, plant_params_from_config
from cableflight.sim.sitl_server import SitlServer
from cableflight.sim.vehicle import SimulatedCopter

FLIGHT_TIMEOUT_S = 120.0


def leg_mission(east_m: float = 25.0, height_m: float = 4.0, fence: Fence | None = None) -> Mission:
    """Take off, one long leg east (the flight stays ACTIVE while faults go in), land."""
    lat, lon, _ = geodetic_from_enu(np.array([east_m, 0.0, 0.0]), DEFAULT_HOME)
    items = (MissionItem(1, FRAME_GLOBAL_RELATIVE_ALT, NAV_TAKEOFF, z=height_m),
             MissionItem(2, FRAME_GLOBAL_RELATIVE_ALT, NAV_WAYPOINT, x=float(lat), y=float(lon), z=height_m),
             MissionItem(3, FRAME_GLOBAL_RELATIVE_ALT, NAV_LAND))
    return Mission(DEFAULT_HOME, items, fence or Fence())


@dataclass
class Flight:
    daemon: Daemon
    vehicle: SimulatedCopter
    server: SitlServer

    async def until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what} "
                                     f"(state {self.daemon.state.value}, verdict {self.daemon.verdict.reason})")
            await asyncio.sleep(0.01)

    async def state(self, state: FlightState, timeout_s: float = 30.0) -> None:
        await self.until(lambda: self.daemon.state is state, timeout_s, state.value)

    def targets_after(self, t_vehicle_s: float) -> int:
        """SET_ATTITUDE_TARGETs the vehicle received after its own time t."""
        return sum(1 for t, m in self.vehicle_log if t > t_vehicle_s and m == "SET_ATTITUDE_TARGET")

    @property
    def vehicle_log(self) -> list[tuple[float, str]]:
        return self._log

    def __post_init__(self) -> None:
        self._log: list[tuple[float, str]] = []
        receive = self.vehicle.receive

        def logged(msg: Any) -> list[Any]:
            self._log.append((self.vehicle.now_s, msg.get_type()))
            return receive(msg)

        self.vehicle.receive = logged  # type: ignore[method-assign]


def records(tmp: Path, kind: str) -> list[dict[str, Any]]:
    """The flight log's records of one kind."""
    return [r for r in read_flight_log(tmp / "logs").records if r["kind"] == kind]


def flight_config(**failsafe: Any) -> Config:
    config = dry_run_config()
    return config.model_copy(update={"failsafe": config.failsafe.model_copy(update=failsafe)}) if failsafe else config


@contextlib.asynccontextmanager
async def flight(tmp: Path, config: Config, mission: Mission, auto_start: bool = True) -> AsyncIterator[Flight]:
    params = plant_params_from_config(config, (1.0, 0.0, 0.0), 0.7, hover_learns_load=True)
    vehicle = SimulatedCopter(Plant(params, PlantState.at_rest([0.0, 0.0, 0.0]), seed=3), mission.home, seed=3,
                              position_ready_after_s=0.5)
    server = SitlServer(vehicle, port=0)
    async with asyncio.TaskGroup() as tg:
        server_task = tg.create_task(server.run())
        await server.ready.wait()
        daemon = Daemon(config, mission, connect=f"tcp:127.0.0.1:{server.bound_port}", auto_start=auto_start,
                        state_dir=tmp, operator_socket=tmp / "op.sock")
        daemon_task = tg.create_task(daemon.run())
        try:
            yield Flight(daemon, vehicle, server)
        finally:
            daemon.stop()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(10.0):
                    await asyncio.shield(daemon_task)
            server_task.cancel()


def fly(tmp: Path, body: Callable[[Flight], Coroutine[Any, Any, None]], config: Config | None = None,
        mission: Mission | None = None, auto_start: bool = True) -> None:
    async def run() -> None:
        async with asyncio.timeout(FLIGHT_TIMEOUT_S), flight(tmp, config or flight_config(), mission or leg_mission(),
                                                             auto_start) as f:
            await body(f)

    asyncio.run(run())
