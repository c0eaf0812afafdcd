"""`cableflight sim` end to end on a short mission: the simulated vehicle as its own process, the real daemon,
its camera and estimator processes, the report. Completed, swing bounded, log complete."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cableflight.flightlog import FlightLog, read_flight_log
from cableflight.mission.files import write_plan
from cableflight.sim.dry_run import leg_mission

ROOT = Path(__file__).resolve().parents[2]


def test_the_dry_run_flies_a_short_mission_and_reports_it(tmp_path: Path) -> None:
    plan = tmp_path / "hop.plan"
    write_plan(leg_mission(east_m=4.0, height_m=3.0), plan)
    out = tmp_path / "run"
    # A directory used before: an earlier flight's log stays, and the report is about this flight only.
    earlier = FlightLog(out / "logs")
    for index in range(3):
        earlier.write("waypoint", index=index, position=[9.0, 9.0, 3.0])
    earlier.close()
    run = subprocess.run([sys.executable, "-m", "cableflight", "--log-level", "warning", "sim", "--mission", str(plan),
                          "--out", str(out), "--timeout", "150"],
                         capture_output=True, text=True, timeout=240, cwd=ROOT, check=False)
    assert run.returncode == 0, run.stderr[-2000:]

    summary = json.loads((out / "report" / "summary.json").read_text())
    assert summary["mission_completed"] is True and summary["final_state"] == "done"
    assert summary["waypoints_reached"] == 1  # the hop east (the take-off point is the launch's)
    assert summary["max_swing_deg"] < 25.0  # a 4 m hop in gusts; the failsafe would hold at 30
    # Latency is recorded and scored, but bounded by tools/bench/latency.py, not here: beside one busy core
    # this flight's p99 was 123 ms, alone 40-50.
    assert 0.0 < summary["latency_p50_ms"] <= summary["latency_p99_ms"] and summary["targets_sent"] > 100
    # What each part of the run cost while the mission was flown: every process was measured, and the
    # totals are their sums (the daemon here, the estimator, the camera and the vehicle its own processes).
    cores = summary["cpu_cores"]
    assert all(cores[part] is not None and 0.0 < cores[part] < 2.5
               for part in ("daemon", "estimator", "sim_camera", "sim_vehicle")), cores
    assert cores["daemon_total"] == pytest.approx(cores["daemon"] + cores["estimator"], abs=2e-3)
    assert cores["sim_total"] == pytest.approx(cores["sim_camera"] + cores["sim_vehicle"], abs=2e-3)
    # The real estimator on the rendered cable. theta_L is its weak axis: where the cable hangs nearly
    # still, tracking it at the Bezier's extrapolation let it drift (6.0 and 7.7 deg RMSE on this hop;
    # held where last seen, 1.9-2.1).
    assert summary["rmse_deg"]["phi_L"] < 1.0 and summary["rmse_deg"]["theta_L"] < 3.5, summary["rmse_deg"]
    for plot in ("trajectory", "cable", "commands", "latency", "states"):
        assert (out / "report" / f"{plot}.png").stat().st_size > 10_000

    assert earlier.path.exists()
    [this_flight] = [f for f in sorted((out / "logs").glob("flight-*.jsonl")) if f != earlier.path]
    log = read_flight_log(this_flight)
    assert log.skipped_lines == 0
    [reached] = [r for r in log.records if r["kind"] == "waypoint"]
    np.testing.assert_allclose(reached["position"], [4.0, 0.0, 3.0], atol=0.35)
    moves = [r["to"] for r in log.records if r["kind"] == "transition"]
    assert moves == ["connected", "ready", "takeoff", "active", "landing", "done"]
    telemetry = np.array([r["t_s"] for r in log.records if r["kind"] == "telemetry"])
    assert np.diff(telemetry).max() < 1.0  # no second of the flight missing
    kinds = {r["kind"] for r in log.records}
    assert {"estimate", "command", "truth", "sent", "verdict", "preflight"} <= kinds
