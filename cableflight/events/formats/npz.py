"""The project's own format: a compressed .npz with columns t, x, y, p and the sensor size."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EventArray, Recording, make_events, validate_events

__all__ = ["read_npz", "write_npz"]

_COLUMNS = {"t": np.int64, "x": np.uint16, "y": np.uint16, "p": np.uint8}
_FORMAT_VERSION = 1


def write_npz(path: Path, events: EventArray, width: int, height: int) -> None:
    """Write events and sensor size; columns are stored separately so they compress well."""
    with path.open("wb") as fh:
        np.savez_compressed(
            fh,
            t=events["t"],
            x=events["x"],
            y=events["y"],
            p=events["p"],
            sensor=np.array([width, height], dtype=np.int32),
            version=np.array([_FORMAT_VERSION], dtype=np.int32),
        )


def read_npz(path: Path) -> Recording:
    """Read a file written by write_npz, checking every column."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in (*_COLUMNS, "sensor") if k not in data.files]
            if missing:
                raise InputFileError(f"{path}: not a cableflight event file: missing array(s) {missing}")
            columns = {k: data[k] for k in _COLUMNS}
            sensor = data["sensor"]
    except (zipfile.BadZipFile, EOFError, ValueError, OSError) as exc:
        raise InputFileError(f"{path}: corrupt or truncated .npz: {exc}") from None
    lengths = {k: v.shape for k, v in columns.items()}
    if len({s for s in lengths.values()}) != 1 or len(next(iter(lengths.values()))) != 1:
        raise InputFileError(f"{path}: columns t, x, y, p must be 1-D and of equal length, got {lengths}")
    for name, dtype in _COLUMNS.items():
        if not np.can_cast(columns[name].dtype, dtype, casting="same_kind"):
            raise InputFileError(f"{path}: column {name} has type {columns[name].dtype}, expected {dtype}")
    if sensor.shape != (2,):
        raise InputFileError(f"{path}: 'sensor' must hold [width, height], got shape {sensor.shape}")
    width, height = int(sensor[0]), int(sensor[1])
    events = make_events(columns["t"], columns["x"], columns["y"], columns["p"])
    validate_events(events, str(path), width, height)
    return Recording(events=events, width=width, height=height, format="npz")
