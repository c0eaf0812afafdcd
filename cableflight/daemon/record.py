"""The flight record: the telemetry written to the flight log at 10 Hz, the log flushed as often (a crash
or `kill -9` loses at most that much) and fsynced every few seconds (a power cut), and the optional
recording of the camera's events and the attitude beside them."""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from pathlib import Path

from cableflight.config import Config
from cableflight.daemon.flight import Flight
from cableflight.daemon.route import Route
from cableflight.events.recorder import Recorder

__all__ = ["FlightRecord", "make_recorder"]

TELEMETRY_LOG_PERIOD_S = 0.1
FSYNC_PERIOD_S = 5.0


def make_recorder(config: Config, state_dir: Path) -> Recorder | None:
    """The event recorder `[daemon] record_events` asks for, in the state directory's recordings/."""
    cam, d = config.camera, config.daemon
    if not d.record_events:
        return None
    return Recorder(state_dir / "recordings", cam.width, cam.height, d.record_max_mb << 20,
                    keep_bytes=d.record_keep_mb << 20)


class FlightRecord:
    def __init__(self, flight: Flight, route: Route) -> None:
        self.flight, self.route = flight, route

    async def run(self) -> None:
        flightlog, tm = self.flight.log, self.flight.ap.telemetry
        last_sync = time.monotonic()
        while True:
            await asyncio.sleep(TELEMETRY_LOG_PERIOD_S)
            truth, vehicle = tm.cable_truth, self.flight.vehicle
            flightlog.write(
                "telemetry", boot_s=tm.autopilot_boot_s, position=tm.position_m, velocity=tm.velocity_m_s,
                attitude=tm.attitude_rad, mode=vehicle.mode if vehicle else None, armed=tm.armed,
                battery_pct=tm.battery_remaining_pct, state=self.flight.state.value, waypoint=self.route.waypoint,
                truth=None if truth is None else [truth.t_boot_s, truth.phi_L, truth.theta_L, truth.phi_L_dot,
                                                  truth.theta_L_dot])
            flightlog.flush()
            if time.monotonic() - last_sync > FSYNC_PERIOD_S:
                last_sync = time.monotonic()
                with contextlib.suppress(OSError, ValueError):
                    await asyncio.to_thread(os.fsync, flightlog.fileno())
