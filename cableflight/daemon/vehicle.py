"""The vehicle: the mode changes and the launch the mission state asks for (one at a time, from a bounded
queue, so `_apply` never waits on the autopilot), and the watch that turns what the vehicle does (link,
mode, arming, touchdown) into the state machine's events."""

from __future__ import annotations

import asyncio
import time

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.daemon.cable_feed import CableView
from cableflight.daemon.flight import Flight
from cableflight.daemon.route import Route
from cableflight.logs import get_logger
from cableflight.mavlink.commands import CommandError
from cableflight.mission.states import (
    Action,
    Airborne,
    FlightState,
    LaunchFailed,
    LinkDown,
    LinkUp,
    Touchdown,
    VehicleMode,
)

__all__ = ["Vehicle"]

log = get_logger("cableflight.daemon")
COMMAND_QUEUE = 16
VEHICLE_WATCH_PERIOD_S = 0.05
LAUNCH_TIMEOUT_S = 60.0
CABLE_IN_AIR_TIMEOUT_S = 10.0
HEARTBEAT_CATCH_UP_S = 3.0  # ArduPilot's heartbeat is 1 Hz
MODES = {Action.MODE_BRAKE: "BRAKE", Action.MODE_RTL: "RTL", Action.MODE_LAND: "LAND", Action.MODE_GUIDED: "GUIDED"}


def _mode_name(mode: object) -> str:
    return str(getattr(mode, "name", mode))


class Vehicle:
    def __init__(self, flight: Flight, route: Route, cable: CableView, cable_ready_after_s: float) -> None:
        self.flight, self.route, self.cable = flight, route, cable
        self.cable_ready_after_s = cable_ready_after_s  # a valid estimate this fresh: the NMPC may use it
        self.commands: asyncio.Queue[Action] = asyncio.Queue(COMMAND_QUEUE)
        # The mode the daemon last asked for, and when: until the heartbeat shows it (1 Hz), a report of
        # another mode may be the old one still on its way, not a pilot's switch.
        self._mode_asked: tuple[str, float] | None = None

    def request(self, action: Action) -> None:
        if action in MODES:
            self._mode_asked = (MODES[action], time.monotonic())
        try:
            self.commands.put_nowait(action)
        except asyncio.QueueFull:
            log.error("command_queue_full", dropped=action.value)

    def _catching_up(self, vehicle: VehicleMode) -> bool:
        """Whether this mode report may be the one before the daemon's last mode request, still on its way
        (a resume's GUIDED asked, BRAKE's heartbeat arriving after it: read as the pilot taking over, the
        flight went to FAILSAFE). A report that stays past HEARTBEAT_CATCH_UP_S is taken as it is."""
        if self._mode_asked is None:
            return False
        mode, asked_s = self._mode_asked
        if vehicle.mode == mode or time.monotonic() - asked_s > HEARTBEAT_CATCH_UP_S:
            self._mode_asked = None
            return False
        return vehicle.armed

    # ----------------------------------------------------------------- commands
    async def run_commands(self) -> None:
        while True:
            action = await self.commands.get()
            try:
                if action is Action.LAUNCH:
                    await self._launch()
                else:
                    await self._set_mode(MODES[action])
            except CommandError as exc:
                log.error("autopilot_command_failed", action=action.value, error=str(exc))
                self.flight.log.write("command_failed", action=action.value, error=str(exc))
                if action is Action.LAUNCH:
                    self.flight.apply(LaunchFailed(str(exc)))

    async def _set_mode(self, mode: str) -> None:
        try:
            await self.flight.ap.commander.set_mode(mode)
        except CommandError:
            if mode != "BRAKE":
                raise
            await self.flight.ap.commander.set_mode("LOITER")  # BRAKE may be refused (no position): LOITER holds too

    async def _launch(self) -> None:
        tm, c = self.flight.ap.telemetry, self.flight.ap.commander
        refs = self.route.references()
        if refs is None and not tm.in_air:
            raise CommandError("no mission to take off for: fly the vehicle up by hand, then start")
        height = float(refs[0][2]) if refs is not None else float(tm.position_m[2])
        if not (tm.in_air and tm.armed and _mode_name(tm.mode) == "GUIDED"):
            await c.set_mode("GUIDED")
            if not tm.armed:
                await c.arm()
            if not tm.in_air:
                await c.takeoff(height)
        await self._heartbeat_shows_guided_armed()
        start = tm.autopilot_boot_s
        while abs(tm.position_m[2] - height) > self.route.reached_m:
            name = _mode_name(tm.mode)
            if name != "GUIDED" or not tm.armed:
                raise CommandError(f"pilot took over during the launch (mode {name}, armed {tm.armed})")
            if tm.autopilot_boot_s - start > LAUNCH_TIMEOUT_S:
                raise CommandError(f"not at {height:.1f} m after {LAUNCH_TIMEOUT_S:g} s")
            await asyncio.sleep(0.05)
        await self._wait_for_cable()
        if self.flight.state is FlightState.TAKEOFF:
            self.route.retarget()
            self.flight.apply(Airborne())

    async def _heartbeat_shows_guided_armed(self) -> None:
        """The acks came; the autopilot's next heartbeats carry the new mode and armed state."""
        tm = self.flight.ap.telemetry
        deadline = time.monotonic() + HEARTBEAT_CATCH_UP_S
        while not (_mode_name(tm.mode) == "GUIDED" and tm.armed):
            if time.monotonic() > deadline:
                raise CommandError(f"the heartbeat still shows {_mode_name(tm.mode)}, armed {tm.armed}")
            await asyncio.sleep(0.02)

    async def _wait_for_cable(self) -> None:
        """In the air, the estimator needs its history of detections before the NMPC may use it."""
        deadline = time.monotonic() + CABLE_IN_AIR_TIMEOUT_S
        while time.monotonic() - self.cable.latest_s > self.cable_ready_after_s:
            if time.monotonic() > deadline:
                raise CommandError(f"no valid cable estimate {CABLE_IN_AIR_TIMEOUT_S:g} s after reaching the height")
            await asyncio.sleep(0.02)

    # ----------------------------------------------------------------- the watch
    async def watch(self) -> None:
        ap, was_up = self.flight.ap, False
        while True:
            up = ap.configured.is_set() and ap.link.connected.is_set()
            if up != was_up:
                self.flight.apply(LinkUp() if up else LinkDown())
                was_up = up
            tm = ap.telemetry
            if up and tm.mode is not None:
                vehicle = VehicleMode(_mode_name(tm.mode), tm.armed)
                if vehicle != self.flight.vehicle and not self._catching_up(vehicle):
                    self.flight.vehicle = vehicle
                    self.flight.log.write("vehicle_mode", mode=vehicle.mode, armed=vehicle.armed)
                    self.flight.apply(vehicle)
                if not tm.armed and tm.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
                    self.flight.apply(Touchdown())
            await asyncio.sleep(VEHICLE_WATCH_PERIOD_S)
