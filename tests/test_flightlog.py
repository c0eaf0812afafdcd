"""The flight log loses at most the last half second to kill -9, and rotates by size."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cableflight.flightlog import FlightLog, read_flight_log

WRITER = """
import sys, time
from pathlib import Path
from cableflight.flightlog import FlightLog
log = FlightLog(Path(sys.argv[1]), flush_interval_s=0.5)
i = 0
while True:
    log.write("estimate", i=i, wall=time.time())
    i += 1
    time.sleep(0.001)
"""


def test_kill_9_loses_at_most_the_last_half_second(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)])
    time.sleep(2.5)
    killed_at = time.time()
    proc.send_signal(signal.SIGKILL)
    proc.wait(5)
    contents = read_flight_log(tmp_path)
    assert contents.records and contents.skipped_lines <= 1  # at most the line the kill cut
    indices = [r["i"] for r in contents.records]
    assert indices == list(range(len(indices)))  # nothing missing before the last record
    assert killed_at - contents.records[-1]["wall"] < 0.6


def test_rotation_non_finite_values_and_numpy(tmp_path: Path) -> None:
    log = FlightLog(tmp_path, max_bytes=2000)
    for i in range(100):
        log.write("telemetry", i=i, position=np.array([1.0, math.nan, 3.0]), cable=float("inf"))
    log.close()
    contents = read_flight_log(tmp_path)
    assert len(contents.files) > 3 and [r["i"] for r in contents.records] == list(range(100))
    assert contents.records[0]["position"] == [1.0, None, 3.0] and contents.records[0]["cable"] is None
    assert all(json.loads(line) for f in contents.files for line in f.read_text().splitlines())


def test_a_restart_never_appends_to_the_file_a_kill_cut(tmp_path: Path) -> None:
    first = FlightLog(tmp_path)
    first.write("a", n=1)
    first.flush()
    with first.path.open("a") as fh:
        fh.write('{"t_s": 1.0, "kind": "cut mid-li')  # what a kill -9 leaves
    second = FlightLog(tmp_path)  # same second, same stamp
    second.write("b", n=2)
    second.close()
    assert second.path != first.path
    log = read_flight_log(tmp_path)
    assert [r["kind"] for r in log.records] == ["a", "b"] and log.skipped_lines == 1


def test_old_logs_are_deleted_past_the_keep_size_but_never_the_current(tmp_path: Path) -> None:
    for i in range(5):
        (tmp_path / f"flight-20260101-00000{i}-001.jsonl").write_text("x" * 1000 + "\n")
        time.sleep(0.01)  # distinct modification times, oldest first
    log = FlightLog(tmp_path, max_bytes=1500, keep_bytes=3500)  # 5 x 1001 bytes: the two oldest go
    kept = sorted(p.name for p in tmp_path.glob("flight-*.jsonl"))
    assert kept == [f"flight-20260101-00000{i}-001.jsonl" for i in (2, 3, 4)] + [log.path.name]
    tiny = FlightLog(tmp_path / "tiny", max_bytes=100, keep_bytes=1)
    tiny.write("only", text="y" * 50)
    assert tiny.path.exists()


def test_a_log_knows_its_own_files_among_other_flights(tmp_path: Path) -> None:
    """A directory holds every flight's files; a log's `files` are its own (rotations included), and
    reading just those gives just its records."""
    earlier = FlightLog(tmp_path)
    earlier.write("earlier", n=0)
    earlier.close()
    log = FlightLog(tmp_path, max_bytes=500)
    for i in range(40):
        log.write("telemetry", i=i)
    log.close()
    assert len(log.files) > 2 and earlier.path not in log.files and log.files == sorted(log.files)
    assert {r["kind"] for r in read_flight_log(log.files).records} == {"telemetry"}
    assert len(read_flight_log(tmp_path).files) == len(log.files) + 1


def test_a_disk_that_refuses_writes_drops_and_counts_then_resumes_in_a_new_file(tmp_path: Path) -> None:
    """The file's descriptor is pointed at /dev/full, where the kernel answers every write with ENOSPC
    as a full disk does: the writers never see an error, nothing piles up, and a second later a new
    file opens with the gap's record."""
    now = [0.0]
    log = FlightLog(tmp_path, flush_interval_s=0.1, clock=lambda: now[0])
    log.write("before", n=0)
    log.flush()
    fd = log.fileno()
    full = os.open("/dev/full", os.O_WRONLY)
    os.dup2(full, fd)
    os.close(full)
    for i in range(50):  # 50 records in 0.5 s: refused at the first flush
        now[0] += 0.01
        log.write("during", n=i, pad="x" * 2000)
    assert log.failing and log.lost >= 40
    refused = log.lost
    now[0] += 1.0  # past the retry: a new file (on this disk, with space again)
    log.write("after", n=1)
    assert not log.failing and log.lost == refused
    log.close()
    contents = read_flight_log(tmp_path)
    kinds = [r["kind"] for r in contents.records]
    assert kinds[0] == "before" and kinds[-2:] == ["log_gap", "after"]
    gap = contents.records[-2]
    assert gap["lost"] == refused and gap["error"] == "No space left on device" and gap["since_s"] <= 0.5
    assert kinds.count("during") + refused == 50  # each record either written or counted lost
