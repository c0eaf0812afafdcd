"""Mission files: round trips through both formats, the example mission, and errors naming line or item."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cableflight.mission.files import read_flight_mission, read_mission, write_plan, write_waypoints
from cableflight.mission.geodesy import enu_from_geodetic, geodetic_from_enu
from cableflight.mission.plan import Fence, Mission, MissionError, MissionItem

ROOT = Path(__file__).resolve().parents[2]
HOME = (47.397742, 8.545594, 488.0)
WPL_HOME = "QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t47.39\t8.54\t488\t1\n"


def _mission(points: list[tuple[float, float, float]]) -> Mission:
    items = [MissionItem(1, 3, 22, z=points[0][2])]
    for i, (e, n, u) in enumerate(points, start=2):
        lat, lon, _ = geodetic_from_enu([e, n, 0.0], HOME)
        items.append(MissionItem(i, 3, 16, param1=1.5, x=float(lat), y=float(lon), z=u))
    items.append(MissionItem(len(items) + 1, 3, 21))
    return Mission(HOME, tuple(items))


points_strategy = st.lists(st.tuples(st.floats(-300, 300), st.floats(-300, 300), st.floats(2.0, 100.0)),
                           min_size=1, max_size=8)


@settings(max_examples=30, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(points=points_strategy)
def test_both_formats_round_trip(tmp_path: Path, points: list[tuple[float, float, float]]) -> None:
    mission = _mission(points)
    for name, writer in (("m.waypoints", write_waypoints), ("m.plan", write_plan)):
        path = tmp_path / name
        writer(mission, path)
        again = read_mission(path)
        assert again.home == mission.home and again.items == mission.items, name
        np.testing.assert_allclose(again.reference_points()[1:-1], np.array(points), atol=1e-3)


@given(st.floats(-60, 60), st.floats(-170, 170), st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000),
                                                           st.floats(-50, 500)))
def test_geodesy_round_trip(lat: float, lon: float, enu: tuple[float, float, float]) -> None:
    home = (lat, lon, 100.0)
    back = enu_from_geodetic(*geodetic_from_enu(np.array(enu), home), home)
    np.testing.assert_allclose(back, enu, atol=1e-4)


def test_example_mission_is_four_references_in_a_fence() -> None:
    for name in ("square-5m.plan", "square-5m.waypoints"):
        mission = read_mission(ROOT / "missions" / name)
        refs = mission.reference_points()
        np.testing.assert_allclose(refs[1:5, :2], [[5, 0], [5, 5], [0, 5], [0, 0]], atol=0.01)
        assert np.all(refs[:5, 2] == 10.0)
    assert read_mission(ROOT / "missions" / "square-5m.plan").fence.polygons


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("a.waypoints", WPL_HOME + "1\t0\t3\t16\t0\t0\n",
         "a.waypoints: line 3: 6 fields"),
        ("b.waypoints", WPL_HOME + "1\t0\t3\t16\t0\t0\t0\t0\tx\t8.54\t10\t1\n",
         "b.waypoints: line 3: not a number"),
        ("c.waypoints", WPL_HOME + "1\t0\t3\t82\t0\t0\t0\t0\t47.39\t8.54\t10\t1\n",
         "c.waypoints: item 1: NAV_SPLINE_WAYPOINT cannot be flown by cableflight"),
        ("d.waypoints", WPL_HOME + "1\t0\t3\t16\t0\t0\t0\t0\t47.39\t8.54\t500\t1\n",
         "d.waypoints: item 1: altitude 500.0 m above home"),
        ("e.waypoints", WPL_HOME + "1\t0\t3\t16\t0\t0\t0\t0\t47.5\t8.54\t10\t1\n",
         "e.waypoints: item 1: 12231 m from home, allowed 1000 m"),
        ("f.plan", '{"fileType": "Plan", "mission": {"plannedHomePosition": [47.39, 8.54, 488], "items": '
                   '[{"type": "ComplexItem"}]}}', "f.plan: item 1: 'ComplexItem' items"),
        ("g.plan", '{"fileType": "Plan", "mission": {"items": []}}', "g.plan: mission.plannedHomePosition"),
        ("h.plan", '{"fileType": "Plan",\n "mission": {', "h.plan: line 2: invalid JSON"),
        ("i.txt", "hello\n", "i.txt: not a mission file"),
    ],
)
def test_bad_files_name_the_line_or_item(tmp_path: Path, name: str, text: str, message: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MissionError) as err:
        read_flight_mission(path)
    assert str(err.value).startswith(str(tmp_path / message.split(":", 1)[0]))
    assert message.split(": ", 1)[1] in str(err.value)
    assert "\n" not in str(err.value)


def test_waypoint_outside_the_fence_is_refused(tmp_path: Path) -> None:
    mission = _mission([(50.0, 0.0, 10.0)])
    corners = [geodetic_from_enu([e, n, 0.0], HOME)[:2] for e, n in [(-20, -20), (20, -20), (20, 20), (-20, 20)]]
    fenced = Mission(mission.home, mission.items, Fence(polygons=(tuple((float(a), float(b)) for a, b in corners),)))
    write_plan(fenced, tmp_path / "f.plan")
    with pytest.raises(MissionError, match="waypoint 2 lies outside the geofence"):
        read_flight_mission(tmp_path / "f.plan")
