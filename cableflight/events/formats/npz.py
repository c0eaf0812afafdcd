"""The project's own format: a compressed .npz with columns t, x, y, p and the sensor size."""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EventArray, Recording, make_events, validate_events

__all__ = ["iter_npz", "npz_resolution", "read_npz", "write_npz"]

# Every way numpy and zipfile report a damaged archive, all named as the file's fault: besides BadZipFile
# and a cut stream, zipfile raises NotImplementedError for a compression method or flag bit it does not
# support (a flipped byte makes one), RuntimeError for an entry marked encrypted, and zlib.error for bad
# deflate data.
DAMAGED = (zipfile.BadZipFile, zlib.error, EOFError, ValueError, OSError, NotImplementedError, RuntimeError)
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
    except DAMAGED as exc:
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


def npz_resolution(path: Path) -> tuple[int | None, int | None]:
    try:
        with np.load(path, allow_pickle=False) as data:
            sensor = data["sensor"] if "sensor" in data.files else None
    except DAMAGED as exc:
        raise InputFileError(f"{path}: corrupt or truncated .npz: {exc}") from None
    return (int(sensor[0]), int(sensor[1])) if sensor is not None and sensor.shape == (2,) else (None, None)


def iter_npz(path: Path, block_events: int = 1 << 19) -> Iterator[EventArray]:
    """The events, block_events at a time, decompressed from the four column members in step."""
    width, height = npz_resolution(path)
    try:
        with zipfile.ZipFile(path) as archive:
            members = {k: archive.open(f"{k}.npy") for k in _COLUMNS}
            try:
                dtypes, n = _member_headers(members, path)
                for start in range(0, n, block_events):
                    count = min(block_events, n - start)
                    cols = {k: np.frombuffer(_read_exact(m, count * dtypes[k].itemsize, path), dtypes[k])
                            for k, m in members.items()}
                    events = make_events(cols["t"], cols["x"], cols["y"], cols["p"])
                    validate_events(events, str(path), width, height)
                    yield events
            finally:
                for member in members.values():
                    member.close()
    except (*DAMAGED, KeyError) as exc:  # KeyError: a column's member is missing
        raise InputFileError(f"{path}: corrupt or truncated .npz: {exc}") from None


def _member_headers(members: dict[str, IO[bytes]], path: Path) -> tuple[dict[str, np.dtype[Any]], int]:
    dtypes: dict[str, np.dtype[Any]] = {}
    lengths = set()
    for name, member in members.items():
        version = np.lib.format.read_magic(member)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        shape, fortran, dtype = read_header(member)
        if len(shape) != 1 or fortran:
            raise InputFileError(f"{path}: column {name} must be 1-D, got shape {shape}")
        if not np.can_cast(dtype, _COLUMNS[name], casting="same_kind"):
            raise InputFileError(f"{path}: column {name} has type {dtype}, expected {_COLUMNS[name]}")
        dtypes[name] = dtype
        lengths.add(shape[0])
    if len(lengths) != 1:
        raise InputFileError(f"{path}: columns t, x, y, p must be of equal length, got {sorted(lengths)}")
    return dtypes, lengths.pop()


def _read_exact(member: IO[bytes], size: int, path: Path) -> bytes:
    data = member.read(size)
    if len(data) < size:
        raise InputFileError(f"{path}: a column ends early (truncated .npz)")
    return data
