"""`cableflight fly --exit-when-done` as a user runs it against a SITL: it flies the mission, and exits 0
by itself once the flight is DONE."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from cableflight.flightlog import read_flight_log
from cableflight.mission.files import write_plan
from cableflight.sim.dry_run import DEFAULT_HOME, dry_run_config, free_port, leg_mission, start_sitl, stop_process
from cableflight.sim.recording import config_toml

ROOT = Path(__file__).resolve().parents[2]


def test_fly_exits_by_itself_once_the_flight_is_done(tmp_path: Path) -> None:
    config = dry_run_config()
    config = config.model_copy(update={"daemon": config.daemon.model_copy(
        update={"state_dir": str(tmp_path / "state"), "operator_socket": str(tmp_path / "op.sock")})})
    config_file = tmp_path / "fly.toml"
    config_file.write_text(config_toml(config))
    plan = tmp_path / "hop.plan"
    write_plan(leg_mission(east_m=3.0, height_m=3.0, home=DEFAULT_HOME), plan)
    port = free_port()
    # In a breeze, as the dry run flies: a cable hanging dead still makes no events to see it by.
    vehicle = start_sitl(port, DEFAULT_HOME, config_file, tmp_path / "sitl.log", ("--wind", "1.0", "--gust", "0.7"))
    try:
        fly = subprocess.run([sys.executable, "-m", "cableflight", "--log-level", "warning", "fly", "--config",
                              str(config_file), "--connect", f"tcp:127.0.0.1:{port}", "--mission", str(plan),
                              "--auto-start", "--exit-when-done"],
                             capture_output=True, text=True, timeout=240, cwd=ROOT, check=False)
    finally:
        stop_process(vehicle, 10.0)
    assert fly.returncode == 0, fly.stderr[-2000:]
    records = read_flight_log(tmp_path / "state" / "logs").records
    states = [r["to"] for r in records if r["kind"] == "transition"]
    assert states[-1] == "done" and "active" in states
    assert records[-1]["kind"] == "stopped" and records[-1]["state"] == "done"  # a clean stop, the log closed
