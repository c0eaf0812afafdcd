"""HDF5 with datasets events/{x,y,t,p}, t in microseconds (DSEC and most public datasets), with DSEC's
`t_offset` and `ms_to_idx`."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EventArray, Recording, make_events, validate_events

__all__ = ["read_hdf5", "write_hdf5"]


def write_hdf5(path: Path, events: EventArray, width: int, height: int) -> None:
    """Write events/{x,y,t,p} (gzip) with the sensor size as attributes of the group, DSEC-style: t relative
    to `t_offset` (us), and `ms_to_idx[k]` the index of the first event at or after k ms."""
    t = events["t"].astype(np.int64)
    t_offset = int(t[0]) if len(t) else 0
    with h5py.File(path, "w") as fh:
        group = fh.create_group("events")
        group.create_dataset("t", data=t - t_offset, compression="gzip", compression_opts=4)
        for name in ("x", "y", "p"):
            group.create_dataset(name, data=events[name], compression="gzip", compression_opts=4)
        group.attrs["width"] = width
        group.attrs["height"] = height
        fh.create_dataset("t_offset", data=np.int64(t_offset))
        ms = np.arange(0, (int(t[-1]) - t_offset) // 1000 + 2 if len(t) else 1) * 1000
        fh.create_dataset("ms_to_idx", data=np.searchsorted(t - t_offset, ms), compression="gzip")


MAX_EXPANSION = 100  # a dataset may unpack to this many times the file's size (DSEC's blosc gets ~5x)


def _attr(group: h5py.Group, name: str) -> int | None:
    value = group.attrs.get(name)
    return None if value is None else int(value)


def read_hdf5(path: Path) -> Recording:
    """Read events/{x,y,t,p}; t is taken as microseconds, as DSEC stores it."""
    try:
        with h5py.File(path, "r") as fh:
            group = fh.get("events")
            if not isinstance(group, h5py.Group):
                raise InputFileError(f"{path}: HDF5 file has no group 'events'")
            missing = [k for k in ("x", "y", "t", "p") if k not in group]
            if missing:
                raise InputFileError(f"{path}: HDF5 group 'events' lacks dataset(s) {missing}")
            limit = MAX_EXPANSION * path.stat().st_size + (1 << 20)
            for k in ("x", "y", "t", "p"):
                data = group[k]
                if not isinstance(data, h5py.Dataset) or data.size * data.dtype.itemsize > limit:
                    raise InputFileError(f"{path}: events/{k} claims more data than the file can hold (damaged?)")
            cols = {k: np.asarray(group[k][()]) for k in ("x", "y", "t", "p")}
            width, height = _attr(group, "width"), _attr(group, "height")
            # DSEC keeps t relative to a t_offset (us) at the file's root.
            offset = int(np.asarray(fh["t_offset"][()])) if "t_offset" in fh else 0
    # h5py reports a damaged file as any of these (a link past the end of the image: RuntimeError).
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise InputFileError(f"{path}: corrupt or truncated HDF5 file: {' '.join(str(exc).split())}") from None
    shapes = {k: v.shape for k, v in cols.items()}
    if len(set(shapes.values())) != 1 or len(shapes["t"]) != 1:
        raise InputFileError(f"{path}: events/x, y, t, p must be 1-D and of equal length, got {shapes}")
    if cols["t"].dtype.kind not in "iu" or cols["x"].dtype.kind not in "iu" or cols["y"].dtype.kind not in "iu":
        raise InputFileError(f"{path}: events/t, x, y must be integer datasets")
    if cols["x"].size and (cols["x"].min() < 0 or cols["y"].min() < 0):
        raise InputFileError(f"{path}: negative pixel coordinates in events/x or events/y")
    events = make_events(cols["t"].astype(np.int64) + offset, cols["x"], cols["y"], cols["p"].astype(np.int64) > 0)
    validate_events(events, str(path), width, height)
    return Recording(events=events, width=width, height=height, format="hdf5")
