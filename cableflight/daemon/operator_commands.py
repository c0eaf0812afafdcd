"""What the operator socket's commands do: start, stop and resume become the state machine's events (and
say so when they do nothing in this state); status reports the flight at a glance."""

from __future__ import annotations

from typing import Any

from cableflight.daemon.flight import Flight
from cableflight.daemon.health import HealthWatch
from cableflight.daemon.preflight import Preflight
from cableflight.daemon.route import Route
from cableflight.mission.states import FlightState, OperatorResume, OperatorStart, OperatorStop
from cableflight.runtime.sources import EventIntake

__all__ = ["OperatorCommands"]


class OperatorCommands:
    def __init__(self, flight: Flight, preflight: Preflight, health: HealthWatch, route: Route,
                 intake: EventIntake) -> None:
        self.flight, self.preflight, self.health, self.route, self.intake = flight, preflight, health, route, intake

    async def __call__(self, command: str) -> dict[str, Any]:
        flight = self.flight
        before = flight.state
        if command == "start":
            if flight.state is not FlightState.READY:
                why = f" (preflight: {self.preflight.reason})" if flight.state is FlightState.CONNECTED else ""
                return {"ok": False, "error": f"cannot start in state {flight.state.value}{why}"}
            flight.apply(OperatorStart())
        elif command == "stop":
            flight.apply(OperatorStop())
        elif command == "resume":
            flight.apply(OperatorResume())
        elif command == "status":
            return {"ok": True, **self.status()}
        if flight.state is before and command != "status":
            return {"ok": False, "error": f"{command} does nothing in state {flight.state.value}"}
        return {"ok": True, "state": flight.state.value}

    def status(self) -> dict[str, Any]:
        tm, verdict, vehicle = self.flight.ap.telemetry, self.health.verdict, self.flight.vehicle
        return {"state": self.flight.state.value, "tier": verdict.tier.name, "reason": verdict.reason,
                "preflight": self.preflight.reason, "vehicle_mode": vehicle.mode if vehicle else None,
                "armed": tm.armed, "position_m": [round(float(v), 2) for v in tm.position_m],
                "waypoint": self.route.waypoint, "events": self.intake.events, "sent": self.flight.ap.sender.sent,
                "log_lost": self.flight.log.lost}
