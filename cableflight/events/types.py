"""The one event representation: a structured numpy array in time order, t in integer microseconds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.errors import InputFileError

__all__ = ["EVENT_DTYPE", "EventArray", "Recording", "make_events", "validate_events"]

# Packed like the DAVIS word stream decodes: 13 bytes an event. Batches are slices (views) of one array.
EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])

EventArray = npt.NDArray[np.void]


def make_events(
    t: npt.ArrayLike, x: npt.ArrayLike, y: npt.ArrayLike, p: npt.ArrayLike
) -> EventArray:
    """Pack four equal-length columns into one event array (no reordering, no checks)."""
    t_arr = np.asarray(t)
    out = np.empty(t_arr.shape[0], dtype=EVENT_DTYPE)
    out["t"] = t_arr
    out["x"] = x
    out["y"] = y
    out["p"] = p
    return out


@dataclass(frozen=True, slots=True)
class Recording:
    """Events read from a file, with the sensor size when the file states it."""

    events: EventArray
    width: int | None
    height: int | None
    format: str

    @property
    def duration_us(self) -> int:
        """Time from the first to the last event."""
        if self.events.shape[0] == 0:
            return 0
        return int(self.events["t"][-1]) - int(self.events["t"][0])


def validate_events(
    events: EventArray, source: str, width: int | None = None, height: int | None = None
) -> None:
    """Raise InputFileError if events are out of time order, out of the sensor, or of bad polarity."""
    if events.shape[0] == 0:
        return
    t = events["t"]
    backwards = np.flatnonzero(t[1:] < t[:-1])
    if backwards.size:
        i = int(backwards[0]) + 1
        raise InputFileError(
            f"{source}: event {i}: time goes backwards ({int(t[i])} us after {int(t[i - 1])} us)"
        )
    bad_p = np.flatnonzero(events["p"] > 1)
    if bad_p.size:
        i = int(bad_p[0])
        raise InputFileError(f"{source}: event {i}: polarity must be 0 or 1, got {int(events['p'][i])}")
    for axis, size in (("x", width), ("y", height)):
        if size is None:
            continue
        outside = np.flatnonzero(events[axis] >= size)
        if outside.size:
            i = int(outside[0])
            raise InputFileError(
                f"{source}: event {i}: {axis} = {int(events[axis][i])} lies outside the sensor "
                f"({width}x{height})"
            )
