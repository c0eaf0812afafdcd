"""What the daemon takes in besides events: a load cell's tension for the NMPC, and for the simulated camera a
cable from the vehicle or, as against ArduPilot SITL, a pendulum driven by the telemetry."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cableflight.config import Config
from cableflight.mission.states import FlightState
from cableflight.report import write_report
from cableflight.sim.dry_run import dry_run_config
from tests.daemon.conftest import Flight, flight_config, fly, records


def _with_daemon(**daemon: object) -> Config:
    config = flight_config()
    return config.model_copy(update={"daemon": config.daemon.model_copy(update=daemon)})


def test_without_a_cable_from_the_vehicle_the_camera_renders_a_pendulum_from_telemetry(tmp_path: Path) -> None:
    # As against ArduPilot SITL, which flies no load: the camera's cable hangs from the vehicle's telemetry.
    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        await f.sim_sleep(4.0)
        assert f.daemon.state is FlightState.ACTIVE

    fly(tmp_path, body, config=_with_daemon(sim_cable="pendulum"))
    truth = records(tmp_path, "truth")
    assert truth and {r["source"] for r in truth} == {"pendulum"}
    swing = np.abs(np.array([r["truth"][1:3] for r in truth]))
    assert swing.max() > np.radians(0.5)  # the take-off and the leg swing it
    valid = [r for r in records(tmp_path, "estimate") if r["valid"]]
    assert len(valid) > 200
    summary = write_report(tmp_path / "logs", tmp_path / "report")  # the real estimator follows the pendulum
    # theta_L, along the direction of flight, is the estimator's weak axis in flight (4-5 deg in the dry run).
    assert summary["rmse_deg"]["phi_L"] < 3.0 and summary["rmse_deg"]["theta_L"] < 8.0, summary["rmse_deg"]


def test_a_load_cell_reading_feeds_the_nmpc_while_fresh(tmp_path: Path) -> None:
    max_age_s = flight_config().daemon.tension_max_age_s

    async def body(f: Flight) -> None:
        await f.state(FlightState.ACTIVE, 40.0)
        await f.targets(150, f.vehicle.now_s, "with the load cell")
        f.vehicle.intervals["CABLE_STATE"] = 0.0  # the load cell (and the vehicle's cable) go quiet
        # The sim's clock runs no faster than the wall, so past the cell's max age on it is past it for the
        # daemon too; then enough targets that the last ones were computed without the cell.
        await f.sim_sleep(2.0 * max_age_s)
        await f.targets(20, f.vehicle.now_s, "after the load cell went stale")

    fly(tmp_path, body, config=_with_daemon(tension_value_name="CBL_TENS"))
    commands = records(tmp_path, "command")
    measured = [c for c in commands if c["tension_from"] == "load cell"]
    weight = dry_run_config().cable.load_mass_kg * 9.80665
    tensions = np.array([c["tension_N"] for c in measured])
    assert len(measured) > 100 and np.ptp(tensions) > 0.01 * weight  # it moves with the swing ...
    np.testing.assert_allclose(np.median(tensions), weight, rtol=0.1)  # ... about the load's weight
    assert commands[-1]["tension_from"] == "config (load cell stale)" and commands[-1]["tension_N"] == weight
    assert {r["source"] for r in records(tmp_path, "truth")} == {"vehicle", "pendulum"}  # auto took over
