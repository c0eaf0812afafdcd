"""The one event representation: a structured numpy array in time order, t in integer microseconds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from cableflight.errors import InputFileError

__all__ = ["EVENT_DTYPE", "EventArray", "Recording", "concat_events", "copy_events", "make_events", "validate_events"]

# Packed like the DAVIS word stream decodes: 13 bytes an event. Batches are slices (views) of one array.
EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])

EventArray = npt.NDArray[np.void]

# The same bytes seen as one opaque 13-byte item: numpy copies a structured array field by field (about
# 22 ns an event, measured), a void array as plain memory (about 2.4 ns).
_EVENT_BYTES = np.dtype((np.void, EVENT_DTYPE.itemsize))


def copy_events(dst: EventArray, src: EventArray) -> None:
    """dst[:] = src for two event arrays of one length, at memory speed."""
    dst.view(_EVENT_BYTES)[...] = src.view(_EVENT_BYTES)


def concat_events(parts: list[EventArray]) -> EventArray:
    """The parts, in order, as one new event array (np.concatenate goes field by field and, for a structured
    dtype, promotes the fields in Python on every call)."""
    out = np.empty(sum(len(p) for p in parts), dtype=EVENT_DTYPE)
    at = 0
    for part in parts:
        copy_events(out[at : at + len(part)], part)
        at += len(part)
    return out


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
