"""A helper process notices its daemon's death, whether the daemon is its parent or (a fork server's
child) another process it was told of."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from cableflight.parent_watch import parent_alive


def test_a_named_daemon_is_watched_until_it_dies() -> None:
    daemon = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        alive = parent_alive(daemon.pid)
        assert alive()
    finally:
        daemon.kill()
        daemon.wait()
    assert not alive()


GRANDCHILD = """
import sys, time
from cableflight.parent_watch import parent_alive
alive = parent_alive()
open(sys.argv[1] + ".watching", "w").close()
while alive():
    time.sleep(0.01)
open(sys.argv[1], "w").write("orphaned")
"""
PARENT = """
import subprocess, sys, time
subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]])
time.sleep(60)
"""


def test_without_a_pid_the_parent_is_watched(tmp_path: Path) -> None:
    """The parent SIGKILLed: its child is re-parented, and its check turns False."""
    done = tmp_path / "done"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, GRANDCHILD, str(done)])
    deadline = time.monotonic() + 30
    try:
        while not done.with_name("done.watching").exists():
            assert time.monotonic() < deadline, "the child did not start watching"
            time.sleep(0.05)
    finally:
        parent.kill()
        parent.wait()
    while not done.exists():
        assert time.monotonic() < deadline, "the orphan did not notice"
        time.sleep(0.05)
    assert done.read_text() == "orphaned"

