"""A mission as the autopilot stores it (MAVLink mission items) plus home and geofence, and its checks.

The items are MISSION_ITEM_INT's fields with degrees and metres; item 0 is home, as ArduPilot keeps it.
`reference_points` turns the navigation items into what the NMPC tracks: ENU metres from home, z up
relative to home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from cableflight.errors import CableflightError
from cableflight.mission.geodesy import enu_from_geodetic

__all__ = ["Fence", "Mission", "MissionError", "MissionItem", "check_structure"]

FloatArray = npt.NDArray[np.float64]

# MAV_CMD values of the navigation commands the daemon flies (flyable.py), and those with a position.
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_TAKEOFF, NAV_LAND})
# MAV_FRAME values: altitude above mean sea level, above home, and the frame of DO_ items.
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 5, 6
GLOBAL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})


class MissionError(CableflightError):
    """A mission file or mission is malformed or outside limits; the message names the file and item or line."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MAVLink mission item; x, y in degrees (lat, lon), z in metres in the item's frame."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    current: bool = False
    autocontinue: bool = True


@dataclass(frozen=True, slots=True)
class Fence:
    """Inclusion polygons (lists of (lat, lon)) and circles ((lat, lon), radius m), as QGroundControl plans."""

    polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    circles: tuple[tuple[tuple[float, float], float], ...] = ()

    def contains_enu(self, points_enu: npt.ArrayLike, home: tuple[float, float, float]) -> npt.NDArray[np.bool_]:
        """Whether each ENU point (m from home) lies inside every inclusion zone."""
        pts = np.atleast_2d(np.asarray(points_enu, dtype=float))[:, :2]
        inside = np.ones(len(pts), dtype=bool)
        for poly in self.polygons:
            lat, lon = np.array(poly).T
            inside &= _in_polygon(pts, enu_from_geodetic(lat, lon, home[2], home)[:, :2])
        for (lat0, lon0), radius in self.circles:
            centre = enu_from_geodetic(lat0, lon0, home[2], home)[:2]
            inside &= np.hypot(*(pts - centre).T) <= radius
        return inside


def _in_polygon(pts: FloatArray, poly: FloatArray) -> npt.NDArray[np.bool_]:
    """Even-odd rule, vectorised over points."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = ((y1 > y) != (y2 > y)) & (x < (x2 - x1) * (y - y1) / np.where(y2 == y1, 1e-300, y2 - y1) + x1)
    return np.asarray(np.count_nonzero(crosses, axis=1) % 2 == 1)


@dataclass(frozen=True, slots=True)
class Mission:
    """Home (lat, lon, alt AMSL) and the items after it (seq 1..n), with the plan's geofence if it had one."""

    home: tuple[float, float, float]
    items: tuple[MissionItem, ...]
    fence: Fence = field(default_factory=Fence)

    def autopilot_items(self) -> list[MissionItem]:
        """Item 0 (home, absolute altitude) and the rest, as ArduPilot numbers them."""
        home = MissionItem(0, FRAME_GLOBAL, NAV_WAYPOINT, x=self.home[0], y=self.home[1], z=self.home[2])
        return [home, *self.items]

    def reference_points(self) -> FloatArray:
        """The positions the vehicle must visit, shape (n, 3): east and north metres from home on the tangent
        plane, and the height above home (as the autopilot's local frame keeps it: no curvature drop in z).
        A navigation item without a position (takeoff, land at 0, 0) is where the previous one was."""
        points: list[FloatArray] = []
        for item in self.items:
            if item.command not in NAV_COMMANDS:
                continue
            height = item.z - self.home[2] if item.frame in GLOBAL_FRAMES else item.z
            if (item.x, item.y) != (0.0, 0.0):
                east, north, _ = enu_from_geodetic(item.x, item.y, self.home[2], self.home)
            else:
                east, north = (points[-1][:2] if points else (0.0, 0.0))
            points.append(np.array([east, north, height], dtype=float))
        return np.array(points).reshape(-1, 3)


def check_structure(mission: Mission, source: str) -> None:
    """Raise MissionError naming `source` and the item when the mission is not one an autopilot can store:
    no valid home, items out of sequence, none at all, a position that is not a number. Any command and
    frame is kept as written (what the daemon itself flies is flyable.py's to say)."""
    lat, lon, _ = mission.home
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or (lat, lon) == (0.0, 0.0):
        raise MissionError(f"{source}: home: no valid position ({lat}, {lon})")
    if not mission.items:
        raise MissionError(f"{source}: the mission has no items")
    for i, item in enumerate(mission.items, start=1):
        where = f"{source}: item {item.seq}"
        if item.seq != i:
            raise MissionError(f"{where}: sequence number {item.seq}, expected {i}")
        if not 0 <= item.command <= 0xFFFF or not 0 <= item.frame <= 0xFF:
            raise MissionError(f"{where}: command {item.command} / frame {item.frame} do not fit a mission item")
        if not all(math.isfinite(v) for v in (item.x, item.y, item.z)):
            raise MissionError(f"{where}: latitude, longitude and altitude must be numbers")
