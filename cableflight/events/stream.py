"""`open_events(path)`: any event file, its resolution and duration, and its events in bounded chunks.

HDF5 (slices of the datasets), AEDAT 4.0 and 3.1 (packet by packet), AEDAT 2.0 (blocks of records) and bags
(message by message), RPG text (blocks of lines) and the project's .npz (its four compressed column members
decompressed in step) are all streamed: a 1 GB recording is read a chunk at a time, never whole (tested
with tracemalloc).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cableflight.events.formats import detect_format, read_events
from cableflight.events.types import EVENT_DTYPE, EventArray

__all__ = ["EventFile", "open_events"]

CHUNK_EVENTS = 1 << 19


@dataclass(frozen=True, slots=True)
class EventFile:
    path: Path
    format: str
    width: int | None
    height: int | None

    def chunks(self, chunk_events: int = CHUNK_EVENTS) -> Iterator[EventArray]:
        """The events in file order, at most chunk_events at a time."""
        reader = _streamers().get(self.format, _whole)
        for chunk in reader(self.path):
            for start in range(0, len(chunk), chunk_events):
                yield chunk[start : start + chunk_events]

    def duration_us(self) -> int:
        """From the first to the last event (one pass over the file, in chunks)."""
        first = last = None
        for chunk in self.chunks():
            if len(chunk):
                first = int(chunk["t"][0]) if first is None else first
                last = int(chunk["t"][-1])
        return 0 if first is None or last is None else last - first


def open_events(path: str | Path) -> EventFile:
    """Name the format from the bytes and read the sensor size, without reading the events."""
    p = Path(path)
    fmt = detect_format(p)
    width, height = _resolutions().get(fmt, _resolution_by_reading)(p)
    return EventFile(p, fmt, width, height)


def _resolution_by_reading(path: Path) -> tuple[int | None, int | None]:
    rec = read_events(path)
    return rec.width, rec.height


def _whole(path: Path) -> Iterator[EventArray]:
    yield read_events(path).events


def _hdf5_resolution(path: Path) -> tuple[int | None, int | None]:
    import h5py

    with h5py.File(path, "r") as fh:
        group = fh.get("events")
        attrs = group.attrs if isinstance(group, h5py.Group) else {}
        w, h = attrs.get("width"), attrs.get("height")
        return (None if w is None else int(w)), (None if h is None else int(h))


def _hdf5_chunks(path: Path) -> Iterator[EventArray]:
    import h5py

    with h5py.File(path, "r") as fh:
        group = fh["events"]
        offset = int(np.asarray(fh["t_offset"][()])) if "t_offset" in fh else 0
        n = group["t"].shape[0]
        for start in range(0, n, CHUNK_EVENTS):
            end = min(n, start + CHUNK_EVENTS)
            out = np.empty(end - start, dtype=EVENT_DTYPE)
            out["t"] = group["t"][start:end]
            out["t"] += offset  # in place: no second chunk-sized temporary
            for name in ("x", "y"):
                out[name] = group[name][start:end]
            out["p"] = group["p"][start:end] > 0
            yield out


def _aedat4_resolution(path: Path) -> tuple[int | None, int | None]:
    from cableflight.events.formats import aedat4

    with path.open("rb") as fh:
        _compression, info, _table = aedat4._header(fh, path)
    return next(iter(aedat4._event_streams(info).values()), (None, None))


def _aedat4_chunks(path: Path) -> Iterator[EventArray]:
    from cableflight.events.formats import aedat4

    with path.open("rb") as fh:
        compression, info, data_table = aedat4._header(fh, path)
        yield from aedat4.iter_packets(fh, path, compression, aedat4._event_streams(info), data_table)


def _streamers() -> dict[str, Any]:
    from cableflight.events.formats import aedat, npz, rosbag, text

    return {"npz": npz.iter_npz, "hdf5": _hdf5_chunks, "aedat4": _aedat4_chunks, "aedat2": aedat.iter_aedat2,
            "text": text.iter_text,
            "aedat3.1": aedat.iter_aedat31, "rosbag": rosbag.iter_rosbag, "rosbag2": rosbag.iter_rosbag}


def _resolutions() -> dict[str, Any]:
    from cableflight.events.formats import aedat, npz, rosbag, text

    return {"npz": npz.npz_resolution, "hdf5": _hdf5_resolution, "aedat4": _aedat4_resolution,
            "aedat2": aedat.aedat2_resolution,
            "text": text.text_resolution,
            "aedat3.1": aedat.aedat31_resolution, "rosbag": rosbag.rosbag_resolution,
            "rosbag2": rosbag.rosbag_resolution}
