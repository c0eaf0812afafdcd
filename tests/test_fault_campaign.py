"""The fault campaign's own rules (tools/bench/faults.py): what it draws, and what it counts as a target
streamed where none may be. The campaign itself is a benchmark, run by hand; these are its judge's tests."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools" / "bench"))

import faults


def test_twenty_flights_draw_every_fault_about_equally_battery_last_and_kill_every_fifth() -> None:
    plan = faults.draw_flights(20, seed=1, disk_full_possible=True)
    drawn = [f for _, fs in plan for f in fs]
    counts = {f: drawn.count(f) for f in faults.FAULTS}
    assert min(counts.values()) >= 2, counts
    assert [kind for kind, _ in plan].count("process") == 4
    for kind, fs in plan:
        assert len(fs) == 2 and len(set(fs)) == 2
        if "battery_low" in fs:
            assert fs[-1] == "battery_low"  # it ends the mission: nothing after it
        assert ("daemon_kill" in fs) == (kind == "process")
    without_disk = faults.draw_flights(20, seed=1, disk_full_possible=False)
    assert "disk_full" not in [f for _, fs in without_disk for f in fs]


def test_targets_are_forbidden_after_active_ends_and_out_of_guided_past_a_heartbeat() -> None:
    log = faults.Log([{"t_s": 10.0, "kind": "transition", "to": "active"},
                      {"t_s": 20.0, "kind": "transition", "to": "hold"},
                      {"t_s": 30.0, "kind": "transition", "to": "active"}])
    spans = faults._streaming_spans(log, kills=[35.0], end=50.0)
    assert spans == [(10.0, 20.0), (30.0, 35.0)]
    modes = [(0.0, False), (9.0, True), (25.0, False), (29.0, True), (32.0, False)]
    targets = [15.0, 20.05, 20.5, 31.0, 32.5, 33.5, 36.0]
    # 20.05: in flight as the HOLD began (0.1 s grace); 20.5: after it; 32.5: out of GUIDED 0.5 s, within the
    # heartbeat the daemon hears it by; 33.5: 1.5 s, past it; 36.0: after the kill.
    assert faults._forbidden(targets, spans, modes) == [20.5, 33.5, 36.0]


def test_a_silence_past_the_link_timeout_is_handled_by_either_failsafe_path() -> None:
    limits = faults.dry_run_config().failsafe
    for reason in ("autopilot silent for 3.0 s", "link lost: streaming stopped, the autopilot's failsafes act"):
        log = faults.Log([{"t_s": 13.0, "kind": "transition", "frm": "active", "to": "failsafe", "reason": reason}])
        long = faults.Injection(0, "link_loss", 10.0, 4.6, end_s=20.0)
        faults.JUDGES["link_loss"](log, long, limits)
        assert long.handled and long.react_s == 3.0
    short = faults.Injection(0, "link_loss", 10.0, 2.0, end_s=20.0)
    faults.JUDGES["link_loss"](faults.Log([]), short, limits)
    assert short.handled and short.react_s is None
