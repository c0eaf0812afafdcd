"""The MAVLink mission protocol, client side: upload, download and clear, with retries on silence.

Upload: MISSION_COUNT, then the autopilot asks for each item (MISSION_REQUEST_INT) and ends with a
MISSION_ACK whose result is reported by name. Download: MISSION_REQUEST_LIST, MISSION_COUNT, then we ask
for each item. A lost frame on either side is covered by repeating our last message after a timeout.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from cableflight.errors import CableflightError
from cableflight.mavlink.link import MavLink
from cableflight.mission.plan import MissionItem

__all__ = ["MissionTransferError", "clear_mission", "download_mission", "upload_mission"]

Message = Any
ITEM_TIMEOUT_S = 1.5
RETRIES = 5
_RESULTS = {k: v.name.removeprefix("MAV_MISSION_") for k, v in mav.enums["MAV_MISSION_RESULT"].items()}


class MissionTransferError(CableflightError):
    """The transfer failed: the autopilot's MISSION_ACK result, or silence, named."""


def _item_message(link: MavLink, item: MissionItem, mission_type: int) -> Message:
    return mav.MAVLink_mission_item_int_message(
        link.target_system, link.target_component, item.seq, item.frame, item.command, int(item.current),
        int(item.autocontinue), item.param1, item.param2, item.param3, item.param4,
        round(item.x * 1e7) if _is_global(item.frame) else round(item.x),
        round(item.y * 1e7) if _is_global(item.frame) else round(item.y), float(item.z), mission_type)


def _is_global(frame: int) -> bool:
    return frame in (0, 3, 5, 6, 10, 11)


def _item_from(msg: Message) -> MissionItem:
    scale = 1e7 if _is_global(msg.frame) else 1.0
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
    retries = 0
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
