"""The simulated vehicle's mission protocol, as ArduPilot answers it: uploads item by item (MISSION_COUNT,
MISSION_REQUEST_INT, MISSION_ITEM_INT, the final ACK, a repeat when a request or the ACK was lost),
downloads, clear, set current; missions, fences and rally points each stored as sent. AUTO does not fly them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["MissionStore"]

Message = Any  # a pymavlink MAVLink_message


@dataclass
class _Upload:
    mission_type: int
    count: int
    items: list[Message] = field(default_factory=list)


class MissionStore:
    def __init__(self) -> None:
        self.missions: dict[int, list[Message]] = {mav.MAV_MISSION_TYPE_MISSION: [], mav.MAV_MISSION_TYPE_FENCE: [],
                                                   mav.MAV_MISSION_TYPE_RALLY: []}
        self.current = 0
        self._upload: _Upload | None = None

    def handler(self, kind: str) -> Any:
        """The handler of a message type (lower case), or None if it is not the mission protocol's."""
        return getattr(self, f"on_{kind}", None)

    def on_mission_count(self, msg: Message) -> list[Message]:
        self._upload = _Upload(int(msg.mission_type), int(msg.count))
        if msg.count == 0:
            self.missions[int(msg.mission_type)] = []
            self._upload = None
            return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]
        return [self._mission_request(msg, 0)]

    def _mission_request(self, msg: Message, seq: int) -> Message:
        return mav.MAVLink_mission_request_int_message(msg.get_srcSystem(), msg.get_srcComponent(), seq,
                                                       self._upload.mission_type if self._upload else 0)

    def _mission_ack(self, msg: Message, result: int, mission_type: int | None = None) -> Message:
        kind = int(msg.mission_type) if mission_type is None else mission_type
        return mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, kind)

    def on_mission_item_int(self, msg: Message) -> list[Message]:
        up = self._upload
        stored = self.missions.get(int(msg.mission_type), [])
        if up is None and stored and msg.seq == len(stored) - 1:
            return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]  # our final ACK was lost: say it again
        if up is None or int(msg.mission_type) != up.mission_type:
            return [self._mission_ack(msg, mav.MAV_MISSION_ERROR)]
        if msg.seq != len(up.items):
            if msg.seq < len(up.items):  # a repeat: the request went missing; ask again for the next
                return [self._mission_request(msg, len(up.items))]
            return [self._mission_ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)]
        if up.mission_type == mav.MAV_MISSION_TYPE_MISSION and msg.frame not in (0, 2, 3, 5, 6, 10, 11):
            self._upload = None
            return [self._mission_ack(msg, mav.MAV_MISSION_UNSUPPORTED_FRAME)]
        up.items.append(msg)
        if len(up.items) < up.count:
            return [self._mission_request(msg, len(up.items))]
        self.missions[up.mission_type] = up.items
        self._upload = None
        return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]

    def on_mission_item(self, msg: Message) -> list[Message]:
        # The float variant is deprecated; ArduPilot still answers it, asking for the INT form.
        return [self._mission_ack(msg, mav.MAV_MISSION_UNSUPPORTED)]

    def on_mission_request_list(self, msg: Message) -> list[Message]:
        items = self.missions.get(int(msg.mission_type), [])
        return [mav.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), len(items),
                                                  int(msg.mission_type))]

    def on_mission_request_int(self, msg: Message) -> list[Message]:
        items = self.missions.get(int(msg.mission_type), [])
        if not 0 <= msg.seq < len(items):
            return [self._mission_ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE)]
        it = items[msg.seq]
        current = int(it.seq == self.current)
        return [mav.MAVLink_mission_item_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, int(msg.mission_type))]

    on_mission_request = on_mission_request_int

    def on_mission_ack(self, msg: Message) -> list[Message]:
        return []

    def on_mission_clear_all(self, msg: Message) -> list[Message]:
        self.missions[int(msg.mission_type)] = []
        return [self._mission_ack(msg, mav.MAV_MISSION_ACCEPTED)]

    def on_mission_set_current(self, msg: Message) -> list[Message]:
        if not 0 <= msg.seq < max(len(self.missions[mav.MAV_MISSION_TYPE_MISSION]), 1):
            return [self._mission_ack(msg, mav.MAV_MISSION_INVALID_SEQUENCE, mav.MAV_MISSION_TYPE_MISSION)]
        self.current = int(msg.seq)
        return [mav.MAVLink_mission_current_message(self.current)]
