"""The route: the mission's flying points in the autopilot's local frame, the waypoint flown to, the leg it
is on, the point the NMPC steers at along that leg, and whether points lie inside the mission's fence.

Pure but for reading the telemetry it is given: the control advances it, the vehicle part restarts its leg
after a launch, preflight checks it against the fence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.mavlink.telemetry import Telemetry
from cableflight.mission.geodesy import enu_from_geodetic
from cableflight.mission.legs import lead_point
from cableflight.mission.plan import Mission

__all__ = ["Reached", "Route"]

FloatArray = npt.NDArray[np.float64]
LANDING_BELOW_M = 0.5  # a mission point this close to home's height is a landing: the flight ends there


@dataclass(frozen=True)
class Reached:
    index: int
    of: int  # the last waypoint's index
    last: bool


class Route:
    def __init__(self, mission: Mission | None, telemetry: Telemetry, reached_m: float, settled_m_s: float,
                 max_lead_m: float) -> None:
        self.mission, self.tm = mission, telemetry
        self.reached_m, self.settled_m_s, self.max_lead_m = reached_m, settled_m_s, max_lead_m
        self.target_m: FloatArray | None = None  # the waypoint flown to
        self.leg_start_m: FloatArray | None = None  # where the leg to it began (the NMPC steers along it)
        self.target_yaw = 0.0
        self.waypoint = 0
        self._references: tuple[tuple[float, ...], FloatArray] | None = None  # for the offset they were made at

    def offset(self) -> FloatArray:
        """The mission's home in the autopilot's local ENU (zero until the autopilot's home is known)."""
        home = self.tm.home
        if self.mission is None or home is None:
            return np.zeros(3)
        return np.asarray(enu_from_geodetic(*self.mission.home, home))

    def references(self) -> FloatArray | None:
        """The mission's flying points in the autopilot's local frame, up to a landing item (read-only).

        Worked out once for each home the autopilot gives: the control advances the route every step, and
        a survey of hundreds of waypoints took milliseconds of geodesy a step (51-57 frames/s, not 82-97, on
        a 460-waypoint patrol, tools/bench/soak.py)."""
        if self.mission is None:
            return None
        offset = self.offset()
        key = tuple(float(v) for v in offset)
        if self._references is None or self._references[0] != key:
            refs = self.mission.reference_points() + offset
            flying = [refs[0]]
            for point in refs[1:]:
                if point[2] - offset[2] < LANDING_BELOW_M:
                    break
                flying.append(point)
            points = np.array(flying)
            points.setflags(write=False)
            self._references = (key, points)
        return self._references[1]

    def begin(self) -> None:
        """Streaming starts: the first waypoint after the take-off point, or hold here without a mission."""
        self.waypoint = 1 if self.references() is not None else 0
        self.retarget()

    def retarget(self) -> None:
        """A leg (re)started from here: after a hold or a resume the vehicle may be off the mission's line."""
        refs = self.references()
        position, yaw = self.tm.position_m, self.tm.attitude_rad[2]
        here = position.copy() if np.all(np.isfinite(position)) else None
        self.target_m = here if refs is None else refs[min(self.waypoint, len(refs) - 1)].copy()
        self.leg_start_m = here
        self.target_yaw = float(yaw) if math.isfinite(yaw) else 0.0

    def steer(self, position: FloatArray) -> FloatArray:
        """The point the NMPC is asked to reach: max_lead_m ahead along the leg (legs.py)."""
        assert self.target_m is not None
        start = self.leg_start_m if self.leg_start_m is not None else position
        return lead_point(start, self.target_m, position, self.max_lead_m)

    def advance(self, x: FloatArray) -> Reached | None:
        """At the waypoint and settled there: the next leg starts (unless it was the last)."""
        refs = self.references()
        if refs is None or self.target_m is None:
            return None
        if np.linalg.norm(x[:3] - self.target_m) > self.reached_m or np.linalg.norm(x[3:6]) > self.settled_m_s:
            return None
        reached = Reached(self.waypoint, len(refs) - 1, self.waypoint >= len(refs) - 1)
        if not reached.last:
            self.waypoint += 1
            self.leg_start_m, self.target_m = self.target_m, refs[self.waypoint].copy()
        return reached

    def has_fence(self) -> bool:
        return self.mission is not None and bool(self.mission.fence.polygons or self.mission.fence.circles)

    def in_fence(self, points_m: FloatArray) -> bool:
        """All of these points (the autopilot's local ENU) inside the mission's fence (True without one)."""
        if self.mission is None:
            return True
        return bool(np.all(self.mission.fence.contains_enu(points_m - self.offset(), self.mission.home)))
