"""What every part of the daemon shares: the config, the mission, the autopilot, the flight log, and the
mission state, which only `Daemon._apply` (wiring.py) changes, through `apply`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cableflight.config import Config
from cableflight.flightlog import FlightLog
from cableflight.mavlink.autopilot import Autopilot
from cableflight.mission.plan import Mission
from cableflight.mission.states import Event, FlightState, VehicleMode, may_stream

__all__ = ["Flight"]


@dataclass
class Flight:
    config: Config
    mission: Mission | None
    ap: Autopilot
    log: FlightLog
    apply: Callable[[Event], None]  # the one way to change the state: Daemon._apply
    state: FlightState = FlightState.IDLE
    vehicle: VehicleMode | None = None  # the vehicle's mode and arming as the vehicle watch last saw them

    def may_stream(self) -> bool:
        return may_stream(self.state, self.vehicle)
