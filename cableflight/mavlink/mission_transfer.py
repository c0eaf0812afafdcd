"""The MAVLink mission protocol, client side: upload, download and clear, with retries on silence.

Upload: MISSION_COUNT, then the autopilot asks for each item (MISSION_REQUEST_INT) and ends with a
MISSION_ACK whose result is reported by name. Download: MISSION_REQUEST_LIST, MISSION_COUNT, then we ask
for each item. A lost frame on either side is covered by repeating our last message after a timeout.
Items go as written: any command and frame, NaN params, x and y scaled as the frame has them.
"""

from __future__ import annotations

import asyncio
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.errors import CableflightError
from cableflight.mavlink.link import MavLink
from cableflight.mission.plan import MissionItem

__all__ = ["MissionTransferError", "clear_mission", "download_mission", "upload_mission"]

Message = Any
ITEM_TIMEOUT_S = 1.5
RETRIES = 5
STORAGE_WAITS = 10  # NO_SPACE answers to the count waited out, STORAGE_WAIT_S apart (see upload_mission)
STORAGE_WAIT_S = 1.0
_RESULTS = {k: v.name.removeprefix("MAV_MISSION_") for k, v in mav.enums["MAV_MISSION_RESULT"].items()}


class MissionTransferError(CableflightError):
    """The transfer failed: the autopilot's MISSION_ACK result, or silence, named."""


def _item_message(link: MavLink, item: MissionItem, mission_type: int) -> Message:
    scale = _xy_scale(item.frame, item.command)
    return mav.MAVLink_mission_item_int_message(
        link.target_system, link.target_component, item.seq, item.frame, item.command, int(item.current),
        int(item.autocontinue), item.param1, item.param2, item.param3, item.param4,
        round(item.x * scale), round(item.y * scale), float(item.z), mission_type)


LATLON_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # x, y: degrees * 1e7 (plan.GLOBAL_FRAMES: altitude AMSL)
METRE_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})  # x, y: metres * 1e4
# Commands whose x, y are a place; every other command's are its param5 and param6, sent as they are (ArduPilot
# gives a DO_DIGICAM_CONTROL back in frame 0 with its param5 in x unscaled, whatever frame it was sent in).
PLACED_COMMANDS = frozenset({*range(16, 100), mav.MAV_CMD_DO_SET_HOME, mav.MAV_CMD_DO_LAND_START,
                             mav.MAV_CMD_DO_REPOSITION, mav.MAV_CMD_DO_SET_ROI_LOCATION, mav.MAV_CMD_DO_SET_ROI,
                             *range(5000, 5200)})  # and the fence's and rally points' items


def _xy_scale(frame: int, command: int) -> float:
    """MISSION_ITEM_INT's x and y as the frame and the command have them."""
    if command not in PLACED_COMMANDS:
        return 1.0
    return 1e7 if frame in LATLON_FRAMES else 1e4 if frame in METRE_FRAMES else 1.0


def _item_from(msg: Message) -> MissionItem:
    scale = _xy_scale(msg.frame, msg.command)
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), msg.param1, msg.param2, msg.param3,
                       msg.param4, msg.x / scale, msg.y / scale, float(msg.z), bool(msg.current),
                       bool(msg.autocontinue))


def _from_autopilot(link: MavLink, msg: Message, kind: str) -> bool:
    return bool(msg.get_type() == kind and msg.get_srcSystem() == link.target_system)


async def upload_mission(link: MavLink, items: list[MissionItem], mission_type: int = mav.MAV_MISSION_TYPE_MISSION,
                         timeout_s: float = ITEM_TIMEOUT_S) -> None:
    """Replace the autopilot's mission (item 0 = home first) with `items`."""
    count = mav.MAVLink_mission_count_message(link.target_system, link.target_component, len(items), mission_type)
    last: Message = count
    retries = no_space = 0
    while True:
        waiter = link.expect(lambda m: (_from_autopilot(link, m, "MISSION_REQUEST_INT")
                                        or _from_autopilot(link, m, "MISSION_REQUEST")
                                        or _from_autopilot(link, m, "MISSION_ACK"))
                             and m.mission_type == mission_type)
        link.send(last)
        answer = await waiter.wait(timeout_s)
        if answer is None:
            retries += 1
            if retries > RETRIES:
                raise MissionTransferError(f"mission upload: no answer from the autopilot after {RETRIES} retries")
            continue
        retries = 0
        if answer.get_type() == "MISSION_ACK":
            if answer.type == mav.MAV_MISSION_NO_SPACE and last is count and no_space < STORAGE_WAITS:
                # ArduPilot answers the count with NO_SPACE until its mission storage is up, for seconds
                # after boot; a mission that is too large is still refused after the waits.
                no_space += 1
                await asyncio.sleep(STORAGE_WAIT_S)
                continue
            if answer.type != mav.MAV_MISSION_ACCEPTED:
                raise MissionTransferError(f"mission upload refused: {_RESULTS.get(answer.type, answer.type)}")
            return
        if not 0 <= answer.seq < len(items):
            raise MissionTransferError(f"mission upload: autopilot asked for item {answer.seq} of {len(items)}")
        last = _item_message(link, items[answer.seq], mission_type)


async def download_mission(link: MavLink, mission_type: int = mav.MAV_MISSION_TYPE_MISSION,
                           timeout_s: float = ITEM_TIMEOUT_S) -> list[MissionItem]:
    """The autopilot's mission items (item 0 = home first)."""
    request = mav.MAVLink_mission_request_list_message(link.target_system, link.target_component, mission_type)
    count_msg = await _ask(link, request, lambda m: _from_autopilot(link, m, "MISSION_COUNT")
                           and m.mission_type == mission_type, timeout_s, "mission download: no MISSION_COUNT")
    items: list[MissionItem] = []
    for seq in range(int(count_msg.count)):
        ask = mav.MAVLink_mission_request_int_message(link.target_system, link.target_component, seq, mission_type)
        msg = await _ask(link, ask, lambda m, s=seq: _from_autopilot(link, m, "MISSION_ITEM_INT") and m.seq == s,
                         timeout_s, f"mission download: item {seq} never came")
        items.append(_item_from(msg))
    link.send(mav.MAVLink_mission_ack_message(link.target_system, link.target_component, mav.MAV_MISSION_ACCEPTED,
                                              mission_type))
    return items


async def clear_mission(link: MavLink, mission_type: int = mav.MAV_MISSION_TYPE_MISSION,
                        timeout_s: float = ITEM_TIMEOUT_S) -> None:
    clear = mav.MAVLink_mission_clear_all_message(link.target_system, link.target_component, mission_type)
    ack = await _ask(link, clear, lambda m: _from_autopilot(link, m, "MISSION_ACK"), timeout_s,
                     "mission clear: no MISSION_ACK")
    if ack.type != mav.MAV_MISSION_ACCEPTED:
        raise MissionTransferError(f"mission clear refused: {_RESULTS.get(ack.type, ack.type)}")


async def _ask(link: MavLink, msg: Message, match: Any, timeout_s: float, failure: str) -> Message:
    for _ in range(RETRIES):
        waiter = link.expect(match)
        link.send(msg)
        answer = await waiter.wait(timeout_s)
        if answer is not None:
            return answer
    raise MissionTransferError(f"{failure} after {RETRIES} tries")
