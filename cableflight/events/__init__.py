"""Events: the dtype, file formats and (later) live sources."""

from cableflight.events.formats import FORMATS, detect_format, read_events, write_events
from cableflight.events.types import EVENT_DTYPE, EventArray, Recording, make_events, validate_events

__all__ = [
    "EVENT_DTYPE",
    "FORMATS",
    "EventArray",
    "Recording",
    "detect_format",
    "make_events",
    "read_events",
    "validate_events",
    "write_events",
]
