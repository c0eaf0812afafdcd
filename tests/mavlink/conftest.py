"""A simulated ArduCopter on a loopback port and our Autopilot connected to it, in one event loop."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass
from typing import Any

import numpy as np

from cableflight.mavlink.attitude_target import AttitudeTarget
from cableflight.mavlink.autopilot import Autopilot
from cableflight.sim.plant import Plant, PlantParams, PlantState
from cableflight.sim.sitl_server import SitlServer
from cableflight.sim.vehicle import SimulatedCopter, VehicleFaults

HOME = (47.397742, 8.545594, 488.0)
SPEEDUP = 10.0
SETUP_TIMEOUT_S = 30.0  # a lossy link's setup may need its retries (1.5 s per lost answer)
TEST_TIMEOUT_S = 90.0  # a hung link fails its test instead of the whole run


@dataclass
class Rig:
    vehicle: SimulatedCopter
    server: SitlServer
    autopilot: Autopilot

    async def until(self, condition: Callable[[], bool], sim_s: float, what: str) -> None:
        """Wait until condition() holds, for at most sim_s of simulated time.

        Counted on the simulation's clock: on a busy machine the simulation runs slower than SPEEDUP
        times the wall clock (a landing from 8 m timed out at 10 s of wall time beside two busy
        processes). The wall-clock bound only catches a simulation that has stopped."""
        sim_deadline = self.vehicle.now_s + sim_s
        wall_deadline = time.monotonic() + 4.0 * sim_s / self.server.speedup + 10.0
        while not condition():
            if self.vehicle.now_s > sim_deadline or time.monotonic() > wall_deadline:
                raise AssertionError(f"timed out waiting for {what}")
            await asyncio.sleep(0.005)

    async def sim_sleep(self, sim_s: float) -> None:
        start = self.vehicle.now_s
        await self.until(lambda: self.vehicle.now_s >= start + sim_s, sim_s * 2 + 1, f"{sim_s} s of sim time")

    async def stream_for(self, target: AttitudeTarget, sim_s: float, rate_hz: float = 20.0) -> None:
        """Stream one attitude target at rate_hz of sim time for sim_s of sim time."""
        end = self.vehicle.now_s + sim_s
        while self.vehicle.now_s < end:
            self.autopilot.stream(target)
            await asyncio.sleep(1.0 / rate_hz / self.server.speedup)

    async def airborne(self, altitude_m: float = 10.0) -> None:
        """GUIDED, armed, up at altitude_m and settled."""
        c = self.autopilot.commander
        await self.until(lambda: self.autopilot.telemetry.ekf_position_ok, 10.0, "a position estimate")
        await c.set_mode("GUIDED")
        await c.arm()
        await c.takeoff(altitude_m)
        await self.until(lambda: abs(self.autopilot.telemetry.position_m[2] - altitude_m) < 0.3
                         and abs(self.autopilot.telemetry.velocity_m_s[2]) < 0.2, 40.0, "takeoff")


@contextlib.asynccontextmanager
async def rig(faults: VehicleFaults | None = None, position_ready_after_s: float = 0.5,
              speedup: float = SPEEDUP, signing_key: bytes | None = None) -> AsyncIterator[Rig]:
    """The simulated copter and the daemon's Autopilot; with signing_key both sign with it."""
    # As ArduCopter with MOT_HOVER_LEARN: its hover throttle has learnt the load, so climb rates are tracked.
    plant = Plant(PlantParams(gust_std_m_s=0.0, compensated_mass_kg=8.5), PlantState.at_rest([0.0, 0.0, 0.0]))
    vehicle = SimulatedCopter(plant, HOME, position_ready_after_s=position_ready_after_s, faults=faults)
    server = SitlServer(vehicle, port=0, speedup=speedup, signing_key=signing_key)
    async with asyncio.TaskGroup() as tg:
        server_task = tg.create_task(server.run())
        await server.ready.wait()
        autopilot = Autopilot(f"tcp:127.0.0.1:{server.bound_port}", request_cable_truth=True,
                              signing_key=signing_key)
        link_task = tg.create_task(autopilot.run())
        try:
            async with asyncio.timeout(SETUP_TIMEOUT_S):
                await autopilot.configured.wait()
            yield Rig(vehicle, server, autopilot)
        finally:
            link_task.cancel()
            server_task.cancel()


def run(test: Callable[..., Coroutine[Any, Any, None]], **kwargs: Any) -> None:
    """Run an async test body against a fresh rig."""
    async def body() -> None:
        async with rig(**kwargs) as r:
            await test(r)

    async def bounded() -> None:
        async with asyncio.timeout(TEST_TIMEOUT_S):
            await body()

    asyncio.run(bounded())


def horizontal_velocity(r: Rig) -> np.ndarray:
    return np.asarray(r.autopilot.telemetry.velocity_m_s[:2])
