"""Event file formats behind one name -> (reader, writer) table; the format is detected from the bytes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cableflight.errors import InputFileError
from cableflight.events.formats.aedat import looks_like, read_aedat2, read_aedat31
from cableflight.events.formats.aedat4 import read_aedat4, write_aedat4
from cableflight.events.formats.hdf5 import read_hdf5, write_hdf5
from cableflight.events.formats.npz import read_npz, write_npz
from cableflight.events.formats.rosbag import looks_like_rosbag, read_rosbag, write_rosbag1, write_rosbag2
from cableflight.events.formats.text import read_text, write_text
from cableflight.events.types import EventArray, Recording

__all__ = ["FORMATS", "EventFormat", "detect_format", "read_events", "write_events"]


@dataclass(frozen=True, slots=True)
class EventFormat:
    """A file format: how to recognise, read and write it."""

    name: str
    suffixes: tuple[str, ...]
    read: Callable[[Path], Recording]
    write: Callable[[Path, EventArray, int, int], None] | None  # None: read-only


FORMATS: dict[str, EventFormat] = {
    "npz": EventFormat("npz", (".npz",), read_npz, write_npz),
    "hdf5": EventFormat("hdf5", (".h5", ".hdf5"), read_hdf5, write_hdf5),
    "text": EventFormat("text", (".txt", ".csv"), read_text, write_text),
    "aedat4": EventFormat("aedat4", (".aedat4",), read_aedat4, write_aedat4),
    "aedat3.1": EventFormat("aedat3.1", (".aedat",), read_aedat31, None),
    "aedat2": EventFormat("aedat2", (".aedat", ".dat"), read_aedat2, None),
    "rosbag": EventFormat("rosbag", (".bag",), read_rosbag, write_rosbag1),
    # A ROS 2 bag is a directory; written to a path ending .rosbag2, read from any bag directory.
    "rosbag2": EventFormat("rosbag2", (".rosbag2",), read_rosbag, write_rosbag2),
}

_MAGIC = ((b"PK\x03\x04", "npz"), (b"\x89HDF\r\n\x1a\n", "hdf5"), (b"#!AER-DAT4.0", "aedat4"))


def detect_format(path: Path) -> str:
    """Name the format from the file's first bytes (not its name); a ROS 2 bag is a directory."""
    if path.is_dir():
        if looks_like_rosbag(path, b""):
            return "rosbag2"
        raise InputFileError(f"{path}: a directory, and not a ROS 2 bag (no metadata.yaml)")
    try:
        with path.open("rb") as fh:
            head = fh.read(512)
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read: {exc.strerror}") from None
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    if (aedat := looks_like(head)) is not None:
        return aedat
    if looks_like_rosbag(path, head):
        return "rosbag"
    if not head:
        raise InputFileError(f"{path}: empty file")
    try:
        head.decode("ascii")
    except UnicodeDecodeError:
        raise InputFileError(f"{path}: unknown event file format (not npz, HDF5 or text)") from None
    return "text"


def read_events(path: str | Path) -> Recording:
    """Read a whole event file of any supported format."""
    p = Path(path)
    return FORMATS[detect_format(p)].read(p)


def write_events(path: str | Path, events: EventArray, width: int, height: int) -> None:
    """Write events in the format the file name's suffix selects."""
    p = Path(path)
    for fmt in FORMATS.values():
        if p.suffix.lower() in fmt.suffixes and fmt.write is not None:
            fmt.write(p, events, width, height)
            return
    known = ", ".join(s for f in FORMATS.values() if f.write is not None for s in f.suffixes)
    raise InputFileError(f"{p}: unknown event file suffix {p.suffix!r} (use one of {known})")
