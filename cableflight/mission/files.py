"""Mission files as users have them: QGC WPL 110 (`.waypoints`, MAVProxy/Mission Planner) and
QGroundControl `.plan` (JSON, with home and geofence). Read, checked, written back.

`read_mission` keeps every item as written (any command and frame; a param QGC leaves unset, `null` in
a .plan or `nan` in a .waypoints, stays NaN), for upload, download and show; `read_flight_mission` also
checks that the daemon can fly it (flyable.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from cableflight.mission.flyable import MissionLimits, check_flyable
from cableflight.mission.plan import Fence, Mission, MissionError, MissionItem, check_structure

__all__ = ["read_flight_mission", "read_mission", "write_plan", "write_waypoints"]

WPL_HEADER = "QGC WPL 110"
_WPL_FIELDS = 12


def read_flight_mission(path: str | Path, limits: MissionLimits | None = None) -> Mission:
    """A mission file the daemon can fly (flyable.py); MissionError names the file and the item."""
    mission = read_mission(path)
    check_flyable(mission, str(path), limits)
    return mission


def read_mission(path: str | Path) -> Mission:
    """A .waypoints or .plan file (told apart by content), every item kept; MissionError names file and
    line/item."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(f"{p}: mission file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{p}: cannot read mission file: {exc}") from None
    if text.startswith(WPL_HEADER):
        mission = _parse_wpl(text, str(p))
    elif text.lstrip().startswith("{"):
        mission = _parse_plan(text, str(p))
    else:
        raise MissionError(f"{p}: not a mission file (neither '{WPL_HEADER}' nor a QGroundControl .plan)")
    check_structure(mission, str(p))
    return mission


def _parse_wpl(text: str, source: str) -> Mission:
    items: list[MissionItem] = []
    home: tuple[float, float, float] | None = None
    for lineno, line in enumerate(text.splitlines()[1:], start=2):
        if not line.strip():
            continue
        fields = line.split("\t") if "\t" in line else line.split()
        if len(fields) != _WPL_FIELDS:
            raise MissionError(f"{source}: line {lineno}: {len(fields)} fields, a waypoint line has {_WPL_FIELDS}")
        try:
            seq, current, frame, command = (int(f) for f in fields[:4])
            p1, p2, p3, p4, lat, lon, alt = (float(f) for f in fields[4:11])
            autocontinue = int(fields[11])
        except ValueError:
            raise MissionError(f"{source}: line {lineno}: not a number in {line.strip()!r}") from None
        if not all(math.isfinite(v) for v in (lat, lon, alt)) or any(math.isinf(v) for v in (p1, p2, p3, p4)):
            raise MissionError(f"{source}: line {lineno}: latitude, longitude and altitude must be numbers, "
                               "params numbers or nan")
        if seq == 0:
            home = (lat, lon, alt)
            continue
        items.append(MissionItem(seq, frame, command, p1, p2, p3, p4, lat, lon, alt, bool(current), bool(autocontinue)))
    if home is None:
        raise MissionError(f"{source}: line 2: no home (item 0)")
    return Mission(home, tuple(items))


def _parse_plan(text: str, source: str) -> Mission:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(f"{source}: line {exc.lineno}: invalid JSON: {exc.msg}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan" or not isinstance(doc.get("mission"), dict):
        raise MissionError(f"{source}: not a QGroundControl plan (fileType 'Plan' with a 'mission')")
    mission = doc["mission"]
    home_raw = mission.get("plannedHomePosition")
    if not (isinstance(home_raw, list) and len(home_raw) == 3 and all(isinstance(v, int | float) for v in home_raw)):
        raise MissionError(f"{source}: mission.plannedHomePosition must be [lat, lon, alt]")
    items = [_plan_item(raw, i, source) for i, raw in enumerate(mission.get("items", []), start=1)]
    return Mission((float(home_raw[0]), float(home_raw[1]), float(home_raw[2])), tuple(items),
                   _plan_fence(doc.get("geoFence"), source))


def _plan_item(raw: Any, seq: int, source: str) -> MissionItem:
    where = f"{source}: item {seq}"
    if not isinstance(raw, dict):
        raise MissionError(f"{where}: not an object")
    if raw.get("type") != "SimpleItem":
        raise MissionError(f"{where}: {raw.get('type')!r} items (surveys, structure scans) are not supported")
    params = raw.get("params")
    if not (isinstance(params, list) and len(params) == 7):
        raise MissionError(f"{where}: params must hold 7 values")
    try:
        # QGC writes an unset param (NaN) as null; unset in the position it means 0.
        values = [math.nan if v is None else float(v) for v in params[:4]] + [
            0.0 if v is None else float(v) for v in params[4:]]
        command, frame = int(raw["command"]), int(raw["frame"])
    except (KeyError, TypeError, ValueError):
        raise MissionError(f"{where}: command, frame and params must be numbers") from None
    p1, p2, p3, p4, x, y, z = values
    return MissionItem(seq, frame, command, p1, p2, p3, p4, x, y, z, autocontinue=bool(raw.get("autoContinue", True)))


def _plan_fence(raw: Any, source: str) -> Fence:
    if not raw:
        return Fence()
    try:
        polygons = tuple(tuple((float(p[0]), float(p[1])) for p in poly["polygon"])
                         for poly in raw.get("polygons", []) if poly.get("inclusion", True))
        circles = tuple(((float(c["circle"]["center"][0]), float(c["circle"]["center"][1])),
                         float(c["circle"]["radius"])) for c in raw.get("circles", []) if c.get("inclusion", True))
    except (KeyError, TypeError, ValueError, IndexError):
        raise MissionError(f"{source}: geoFence: polygons need [[lat, lon], ...], circles a center and a radius"
                           ) from None
    if any(len(poly) < 3 for poly in polygons):
        raise MissionError(f"{source}: geoFence: a polygon needs at least 3 vertices")
    return Fence(polygons, circles)


def write_waypoints(mission: Mission, path: str | Path) -> None:
    """QGC WPL 110, tab-separated, home as item 0 (absolute altitude)."""
    lines = [WPL_HEADER]
    for item in mission.autopilot_items():
        fields = [item.seq, int(item.current), item.frame, item.command, item.param1, item.param2, item.param3,
                  item.param4, item.x, item.y, item.z, int(item.autocontinue)]
        lines.append("\t".join(_fmt(v) for v in fields))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_plan(mission: Mission, path: str | Path) -> None:
    """A QGroundControl plan: mission with home, and the geofence."""
    items = [{"type": "SimpleItem", "autoContinue": item.autocontinue, "command": item.command,
              "doJumpId": item.seq, "frame": item.frame,
              "params": [_json_number(v) for v in (item.param1, item.param2, item.param3, item.param4, item.x, item.y,
                                                   item.z)]}
             for item in mission.items]
    fence = {"version": 2, "circles": [{"circle": {"center": list(c), "radius": r}, "inclusion": True, "version": 1}
                                       for c, r in mission.fence.circles],
             "polygons": [{"inclusion": True, "polygon": [list(p) for p in poly], "version": 1}
                          for poly in mission.fence.polygons]}
    doc = {"fileType": "Plan", "version": 1, "groundStation": "cableflight",
           "mission": {"version": 2, "firmwareType": 3, "vehicleType": 2, "cruiseSpeed": 5, "hoverSpeed": 2,
                       "plannedHomePosition": list(mission.home), "items": items},
           "geoFence": fence, "rallyPoints": {"version": 2, "points": []}}
    Path(path).write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def _json_number(v: float) -> float | None:
    """NaN as QGC writes it (null): JSON has no NaN."""
    return None if math.isnan(v) else v


def _fmt(v: float | int) -> str:
    return str(v) if isinstance(v, int) else repr(float(v))

