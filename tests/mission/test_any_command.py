"""A mission file keeps every item a ground station wrote; the daemon says which it flies, skips or refuses."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from cableflight.cli import main
from cableflight.mission.files import read_flight_mission, read_mission, write_plan, write_waypoints
from cableflight.mission.flyable import plan_items
from cableflight.mission.plan import Mission, MissionError, MissionItem
from tests.mission.items import same_items

DATA = Path(__file__).resolve().parents[1] / "data"
SURVEY = DATA / "survey-camera.plan"  # as QGroundControl writes it: DO_ items, a condition, unset params null
ROOT = Path(__file__).resolve().parents[2]


def test_every_item_is_kept_as_written_and_unset_params_stay_unset(tmp_path: Path) -> None:
    mission = read_mission(SURVEY)
    assert [i.command for i in mission.items] == [22, 178, 16, 203, 112, 183, 16, 21]
    assert math.isnan(mission.items[2].param4) and mission.items[3].x == 1.0  # yaw unset; DIGICAM's param5
    for writer, name in ((write_plan, "back.plan"), (write_waypoints, "back.waypoints")):
        writer(mission, tmp_path / name)
        again = read_mission(tmp_path / name)
        assert same_items(again.items, mission.items) and again.home == mission.home
    written = json.loads((tmp_path / "back.plan").read_text())["mission"]["items"]
    assert written[0]["params"][3] is None and written[3]["command"] == 203  # null, as QGC writes it


def test_the_daemon_flies_the_path_and_skips_what_does_not_change_it() -> None:
    plan = {p.seq: (p.command, p.verdict) for p in plan_items(read_flight_mission(SURVEY))}
    assert plan == {1: ("NAV_TAKEOFF", "flies"), 2: ("DO_CHANGE_SPEED", "skips"), 3: ("NAV_WAYPOINT", "flies"),
                    4: ("DO_DIGICAM_CONTROL", "skips"), 5: ("CONDITION_DELAY", "skips"),
                    6: ("DO_SET_SERVO", "skips"), 7: ("NAV_WAYPOINT", "flies"), 8: ("NAV_LAND", "flies")}
    refs = read_flight_mission(SURVEY).reference_points()
    assert len(refs) == 4  # take-off, two waypoints, land: the DO_ and CONDITION_ items add no point


@pytest.mark.parametrize(("command", "why"), [
    (177, "DO_JUMP cannot be flown by cableflight: it changes the order"),
    (82, "NAV_SPLINE_WAYPOINT cannot be flown by cableflight: a navigation command the daemon does not fly"),
    (211, "DO_GRIPPER cannot be flown by cableflight: it would release the load"),
    (40000, "command 40000 cannot be flown by cableflight: not a MAV_CMD"),
])
def test_a_mission_the_daemon_cannot_fly_is_refused_naming_the_item(tmp_path: Path, command: int, why: str,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    base = read_mission(SURVEY)
    items = list(base.items)
    items[3] = MissionItem(4, 2, command, 1.0)
    path = tmp_path / "m.plan"
    write_plan(Mission(base.home, tuple(items)), path)
    assert read_mission(path).items[3].command == command  # the file itself is fine: upload sends it
    with pytest.raises(MissionError, match=f"item 4: {why}"):
        read_flight_mission(path)
    assert main(["mission", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "refuses" in out and f"cableflight fly refuses it: {path}: item 4:" in out
    assert main(["fly", "--config", str(ROOT / "config.toml"), "--mission", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("cableflight: error:") and "item 4" in err and "\n" not in err


def test_show_says_what_the_daemon_does_with_each_item(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["mission", "show", str(SURVEY)]) == 0
    out = capsys.readouterr().out
    assert "DO_DIGICAM_CONTROL" in out and "skips: it does not change the path" in out
    assert "cableflight fly can fly it" in out
