"""`cableflight sitl --speedup 10` and a script flying the example mission through the link: under a minute."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

from cableflight.sim.dry_run import free_port, stop_process

ROOT = Path(__file__).resolve().parents[2]


def test_a_whole_mission_at_speedup_10_in_under_a_minute(tmp_path: Path) -> None:
    port = free_port()
    sitl = subprocess.Popen([sys.executable, "-m", "cableflight", "--log-level", "warning", "sitl", "--port", str(port),
                             "--speedup", "10", "--home", "37.9755,23.7830,150"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
        started = time.monotonic()
        flight = subprocess.run([sys.executable, "tools/fly_mission.py", "missions/square-5m.plan", "--connect",
                                 f"tcp:127.0.0.1:{port}", "--max-rate", "1000"],
                                capture_output=True, text=True, timeout=120, cwd=ROOT, check=False)
        wall = time.monotonic() - started
    finally:
        stop_process(sitl, 10.0)
    assert flight.returncode == 0, flight.stderr[-2000:]
    summary = json.loads(flight.stdout.strip().splitlines()[-1])
    assert summary["completed"] and wall < 60.0
    assert summary["sent_targets"] > 100
