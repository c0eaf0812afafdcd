"""What the daemon does with each item of a mission it flies itself (in GUIDED, leg by leg), and the checks
a mission must pass before it flies it.

A mission file holds whatever a ground station wrote: any MAV_CMD, in any frame, NaN params where QGC
leaves them unset. `mission upload` sends all of it unchanged, as ArduPilot stores it. The daemon flies
the path itself: it flies the navigation items it knows (take-off, waypoints, loiters as waypoints, land,
RTL), skips the items that do not change the path (camera, servo, relay, ROI, speed, conditions: ArduPilot
carries them out in AUTO, the daemon in GUIDED does not), and refuses a mission holding an item that
would change the path or the load in a way it would not fly (another navigation command, a jump, a new
home, a gripper or winch), naming the item.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.mission.geodesy import enu_from_geodetic
from cableflight.mission.plan import (
    GLOBAL_FRAMES,
    NAV_COMMANDS,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    RELATIVE_FRAMES,
    Mission,
    MissionError,
    MissionItem,
)

__all__ = ["ItemPlan", "MissionLimits", "check_flyable", "command_name", "plan_items"]

Verdict = Literal["flies", "skips", "refuses"]
NAV_RANGE = range(16, 100)  # MAV_CMD_NAV_*: where the vehicle goes
CONDITION_RANGE = range(100, 160)  # MAV_CMD_CONDITION_*: when the next item starts
FLOWN = {
    NAV_WAYPOINT: "a leg to it (its hold time is not waited)",
    NAV_LOITER_TIME: "as a waypoint (the loiter time is not held)",
    NAV_TAKEOFF: "the launch, to its height",
    NAV_LAND: "the end of the flying points: the vehicle lands there",
    NAV_RETURN_TO_LAUNCH: "the end of the flying points",
}
REFUSED = {
    mav.MAV_CMD_DO_JUMP: "it changes the order of the items, which the daemon flies in order",
    mav.MAV_CMD_DO_SET_HOME: "it moves home, from which the mission's points are measured",
    mav.MAV_CMD_DO_SET_MODE: "a mode change would take the vehicle out of GUIDED mid-flight",
    mav.MAV_CMD_DO_LAND_START: "a landing sequence is ArduPilot's to fly in AUTO",
    mav.MAV_CMD_DO_GO_AROUND: "a go-around is ArduPilot's to fly in AUTO",
    mav.MAV_CMD_DO_REPOSITION: "it moves the vehicle off the mission's legs",
    mav.MAV_CMD_DO_GRIPPER: "it would release the load the NMPC models",
    mav.MAV_CMD_DO_WINCH: "it would change the cable the NMPC models",
    mav.MAV_CMD_DO_PARACHUTE: "a parachute ends the flight",
    mav.MAV_CMD_DO_AUTOTUNE_ENABLE: "autotune flies the vehicle itself",
    mav.MAV_CMD_DO_GUIDED_LIMITS: "it bounds GUIDED in ways the daemon does not track",
    mav.MAV_CMD_MISSION_START: "it starts ArduPilot's own mission",
}
SKIPPED_SPEED = "the NMPC chooses the speed (the lead point bounds it)"
SKIPPED_CONDITION = "the daemon does not wait on conditions: the next item follows at once"
SKIPPED_DO = "it does not change the path; ArduPilot carries it out in AUTO, the daemon in GUIDED does not"


@dataclass(frozen=True, slots=True)
class ItemPlan:
    seq: int
    command: str
    verdict: Verdict
    why: str


@dataclass(frozen=True, slots=True)
class MissionLimits:
    """What a cable mission may ask: a ceiling, a radius from home."""

    max_altitude_m: float = 120.0  # above home; the usual regulatory ceiling
    min_altitude_m: float = 2.0  # a waypoint lower would drag the load on the ground
    max_distance_m: float = 1000.0  # from home; keeps the flight within radio and visual range


def command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def plan_item(item: MissionItem) -> ItemPlan:
    name = command_name(item.command)
    if item.command in FLOWN:
        return ItemPlan(item.seq, name, "flies", FLOWN[item.command])
    if item.command not in mav.enums["MAV_CMD"]:
        return ItemPlan(item.seq, name, "refuses", "not a MAV_CMD this daemon knows")
    if item.command in REFUSED:
        return ItemPlan(item.seq, name, "refuses", REFUSED[item.command])
    if item.command in NAV_RANGE:
        return ItemPlan(item.seq, name, "refuses", "a navigation command the daemon does not fly (it flies "
                                                   "straight legs between waypoints)")
    if item.command in CONDITION_RANGE:
        return ItemPlan(item.seq, name, "skips", SKIPPED_CONDITION)
    if item.command == mav.MAV_CMD_DO_CHANGE_SPEED:
        return ItemPlan(item.seq, name, "skips", SKIPPED_SPEED)
    return ItemPlan(item.seq, name, "skips", SKIPPED_DO)


def plan_items(mission: Mission) -> list[ItemPlan]:
    """Each item, and what the daemon does with it."""
    return [plan_item(item) for item in mission.items]


def check_flyable(mission: Mission, source: str, limits: MissionLimits | None = None) -> None:
    """Raise MissionError naming `source` and the item when the daemon cannot fly the mission as written."""
    lim = limits or MissionLimits()
    for item in mission.items:
        planned = plan_item(item)
        where = f"{source}: item {item.seq}"
        if planned.verdict == "refuses":
            raise MissionError(f"{where}: {planned.command} cannot be flown by cableflight: {planned.why}")
        if item.command in NAV_COMMANDS:
            _check_nav_item(mission, item, where, lim)
    points = mission.reference_points()
    if len(points) and (mission.fence.polygons or mission.fence.circles):
        outside = ~mission.fence.contains_enu(points, mission.home)
        if outside.any():
            raise MissionError(f"{source}: waypoint {int(np.argmax(outside)) + 1} lies outside the geofence")


def _check_nav_item(mission: Mission, item: MissionItem, where: str, lim: MissionLimits) -> None:
    if item.frame not in GLOBAL_FRAMES | RELATIVE_FRAMES:
        raise MissionError(f"{where}: frame {item.frame} is not a global frame (use 3, relative to home)")
    if not (-90.0 <= item.x <= 90.0 and -180.0 <= item.y <= 180.0):
        raise MissionError(f"{where}: latitude/longitude out of range ({item.x}, {item.y})")
    rel = item.z - mission.home[2] if item.frame in GLOBAL_FRAMES else item.z
    if item.command != NAV_LAND and not (lim.min_altitude_m <= rel <= lim.max_altitude_m):
        raise MissionError(f"{where}: altitude {rel:.1f} m above home, allowed {lim.min_altitude_m:g}-"
                           f"{lim.max_altitude_m:g} m")
    if (item.x, item.y) != (0.0, 0.0):
        east, north, _ = enu_from_geodetic(item.x, item.y, mission.home[2], mission.home)
        distance = float(np.hypot(east, north))
        if distance > lim.max_distance_m:
            raise MissionError(f"{where}: {distance:.0f} m from home, allowed {lim.max_distance_m:g} m")
