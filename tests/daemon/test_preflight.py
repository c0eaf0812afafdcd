"""Preflight against the simulated copter: a vehicle the daemon cannot fly safely is refused, not flown."""

from __future__ import annotations

from pathlib import Path

from cableflight.mission.states import FlightState
from tests.daemon.conftest import Flight, fly, records


def test_a_vehicle_reading_the_thrust_field_as_thrust_is_refused_and_never_sent_a_target(tmp_path: Path) -> None:
    # GUID_OPTIONS bit 3: ArduCopter would take the NMPC's climb rate as raw thrust.
    async def body(f: Flight) -> None:
        await f.until(lambda: "GUID_OPTIONS" in f.daemon.preflight.reason, 30.0, "preflight to name GUID_OPTIONS")
        await f.sim_sleep(2.0)  # auto-start is on: it must still not launch
        assert f.daemon.state is FlightState.CONNECTED and not f.daemon.preflight.passed
        assert f.targets_after(0.0) == 0 and not f.vehicle.armed

    fly(tmp_path, body, vehicle_params={"GUID_OPTIONS": 8 | 1})
    refusals = [r["reason"] for r in records(tmp_path, "preflight") if not r["passed"]]
    assert any("GUID_OPTIONS is 9" in r and "set GUID_OPTIONS = 1" in r for r in refusals), refusals
