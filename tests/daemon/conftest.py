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

from cableflight.config import Config
from cableflight.daemon import Daemon
from cableflight.flightlog import read_flight_log
from cableflight.mission.plan import Mission
from cableflight.mission.states import FlightState
from cableflight.sim.dry_run import dry_run_config, leg_mission, simulated_copter
from cableflight.sim.sitl_server import SitlServer
from cableflight.sim.vehicle import SimulatedCopter

FLIGHT_TIMEOUT_S = 120.0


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

    async def sim_sleep(self, sim_s: float) -> None:
        """Until the vehicle's clock has moved on sim_s: on a busy machine the simulation, and with it the
        flight, runs slower than the wall, and a wall-clock window would hold less of the flight."""
        until_s = self.vehicle.now_s + sim_s
        await self.until(lambda: self.vehicle.now_s >= until_s, 10.0 * sim_s + 10.0, f"{sim_s:g} s of sim time")

    async def targets(self, count: int, after_s: float, what: str) -> None:
        """Until the vehicle has received `count` SET_ATTITUDE_TARGETs after its own time after_s."""
        await self.until(lambda: self.targets_after(after_s) >= count, 30.0 + count / 10.0, f"{count} targets {what}")

    def targets_after(self, t_vehicle_s: float) -> int:
        """SET_ATTITUDE_TARGETs the vehicle received after its own time t."""
        return sum(1 for t, m in self.vehicle_log if t > t_vehicle_s and m == "SET_ATTITUDE_TARGET")

    @property
    def vehicle_log(self) -> list[tuple[float, str]]:
        return self._log

    def __post_init__(self) -> None:
        self._log = log_received(self.vehicle, lambda: self.vehicle.now_s)


def log_received(copter: SimulatedCopter, clock: Callable[[], float]) -> list[tuple[float, str]]:
    """From now on, every message the copter receives is listed as (clock(), its type)."""
    log: list[tuple[float, str]] = []
    receive = copter.receive

    def logged(msg: Any) -> list[Any]:
        log.append((clock(), msg.get_type()))
        return receive(msg)

    copter.receive = logged  # type: ignore[method-assign]
    return log


def records(tmp: Path, kind: str) -> list[dict[str, Any]]:
    """The flight log's records of one kind."""
    return [r for r in read_flight_log(tmp / "logs").records if r["kind"] == kind]


def flight_config(**failsafe: Any) -> Config:
    config = dry_run_config()
    return config.model_copy(update={"failsafe": config.failsafe.model_copy(update=failsafe)}) if failsafe else config


@contextlib.asynccontextmanager
async def flight(tmp: Path, config: Config, mission: Mission, auto_start: bool = True,
                 vehicle_params: dict[str, float] | None = None) -> AsyncIterator[Flight]:
    vehicle = simulated_copter(config, mission.home, seed=3)
    for name, value in (vehicle_params or {}).items():  # set up so before the daemon can read them
        vehicle.params[name][0] = float(value)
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
        mission: Mission | None = None, auto_start: bool = True,
        vehicle_params: dict[str, float] | None = None) -> None:
    async def run() -> None:
        async with asyncio.timeout(FLIGHT_TIMEOUT_S), flight(tmp, config or flight_config(), mission or leg_mission(),
                                                             auto_start, vehicle_params) as f:
            await body(f)

    asyncio.run(run())
