"""Comparing mission items the way a transfer must keep them."""

from __future__ import annotations

import math

from cableflight.mission.plan import MissionItem


def same_items(a: tuple[MissionItem, ...], b: tuple[MissionItem, ...]) -> bool:
    """Equal item by item, a NaN param equal to a NaN param (unset stays unset)."""
    def key(item: MissionItem) -> tuple[object, ...]:
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in
                     (item.seq, item.frame, item.command, item.param1, item.param2, item.param3, item.param4,
                      item.x, item.y, item.z, item.autocontinue))
    return [key(i) for i in a] == [key(i) for i in b]
