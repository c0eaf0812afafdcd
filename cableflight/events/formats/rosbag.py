"""ROS 1 and ROS 2 bags of `dvs_msgs/EventArray` (rpg_dvs_ros), read and written with rosbags.

`Event.msg = uint16 x, uint16 y, time ts, bool polarity`; `EventArray.msg = Header header, uint32 height,
uint32 width, Event[] events`, origin top-left. A ROS 1 message's events are 13 packed little-endian bytes
each, so they are read and written as one numpy view per message (no per-event Python work); ROS 2's CDR
pads each event to its fields' alignment, so those go through rosbags' own (de)serialisation. Event times
are nanoseconds in the bag; here they are microseconds, as everywhere in the project.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EVENT_DTYPE, EventArray, Recording

__all__ = ["iter_rosbag", "looks_like_rosbag", "read_rosbag", "rosbag_resolution", "write_rosbag1",
           "write_rosbag2"]

EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
ARRAY_MSG = "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
ARRAY_TYPE = "dvs_msgs/msg/EventArray"
TOPIC = "/dvs/events"
_ROS1_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
EVENTS_PER_MESSAGE = 30_000  # rpg_dvs_ros packs ~30 Hz at moderate rates


def _typestore(ros2: bool) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types = dict(get_types_from_msg(EVENT_MSG, "dvs_msgs/msg/Event"))
    types.update(get_types_from_msg(ARRAY_MSG, ARRAY_TYPE))
    store.register(types)
    return store


ROS1_MAGIC = b"#ROSBAG V2.0\n"
MAX_CHUNK_BYTES = 512 << 20  # a chunk unpacked: rosbag writes them around 768 kB
OP_BAG_HEADER, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 0x03, 0x05, 0x06, 0x07  # record kinds (the op field)


def looks_like_rosbag(path: Path, head: bytes) -> bool:
    return head.startswith(b"#ROSBAG V2.0") or (path.is_dir() and (path / "metadata.yaml").exists())


def read_rosbag(path: Path) -> Recording:
    """Every dvs_msgs/EventArray in the bag (any topic), time-ordered."""
    size: list[int] = []
    chunks = list(iter_rosbag(path, size))
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    width, height = (size[0], size[1]) if size else (None, None)
    return Recording(events[np.argsort(events["t"], kind="stable")], width, height, "rosbag")


def rosbag_resolution(path: Path) -> tuple[int | None, int | None]:
    """The sensor size of the first EventArray (reads one message)."""
    size: list[int] = []
    for _ in iter_rosbag(path, size):
        break
    return (size[0], size[1]) if size else (None, None)


def iter_rosbag(path: Path, size: list[int] | None = None) -> Iterator[EventArray]:
    """The events of each EventArray message in bag order, one message at a time; `size` gets [w, h]."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    from rosbags.rosbag2 import ReaderError as Ros2ReaderError

    is_ros2 = path.is_dir()
    if not is_ros2:
        _check_ros1_records(path)
    try:
        with AnyReader([path], default_typestore=_typestore(is_ros2)) as reader:
            connections = [c for c in reader.connections if c.msgtype == ARRAY_TYPE]
            if not connections:
                raise InputFileError(f"{path}: no {ARRAY_TYPE} topic in this bag")
            for conn, _t, raw in reader.messages(connections=connections):
                if is_ros2:
                    msg: Any = reader.deserialize(raw, conn.msgtype)
                    width, height, events = int(msg.width), int(msg.height), _from_objects(msg.events)
                else:
                    width, height, events = _parse_ros1(raw, path)
                if size is not None and not size:
                    size.extend((width, height))
                yield events
    # A damaged bag trips rosbags in many ways besides its own errors (a header that is not UTF-8, a field
    # of the wrong size): all are the file's fault, and named as such.
    except (AnyReaderError, Ros1ReaderError, Ros2ReaderError, struct.error, KeyError, ValueError, IndexError,
            OverflowError, EOFError, OSError) as exc:
        why = " ".join(str(exc).split())  # rosbags quotes YAML errors over several lines: one line here
        raise InputFileError(f"{path}: cannot read the bag: {why}") from None


def _check_ros1_records(path: Path) -> None:
    """Every top-level record of a ROS 1 bag (header length, header, data length, data) lies inside the
    file, the index and each chunk's info point at records, and no chunk claims to unpack to more than
    MAX_CHUNK_BYTES: rosbags allocates what a length claims and seeks where the index says (700 MB and
    1.8 GB for 2 kB files, found by fuzzing)."""
    size = path.stat().st_size
    starts: set[int] = set()
    counts = {OP_CHUNK: 0, OP_CONNECTION: 0}
    pointers: list[tuple[int, int]] = []  # (record, where it points)
    wanted = {OP_CHUNK: 0, OP_CONNECTION: 0}
    with path.open("rb") as fh:
        pos = len(ROS1_MAGIC)
        while pos < size:
            fh.seek(pos)
            head = fh.read(4)
            header_len = struct.unpack("<I", head)[0] if len(head) == 4 else size
            if pos + 8 + header_len > size:
                raise InputFileError(f"{path}: record at byte {pos}: its header runs past the end (truncated?)")
            header = fh.read(header_len)
            data_len = struct.unpack("<I", fh.read(4))[0]
            if pos + 8 + header_len + data_len > size:
                raise InputFileError(f"{path}: record at byte {pos}: its data runs past the end (truncated?)")
            op = _header_field(header, b"op")
            kind = op[0] if op and len(op) == 1 else None
            unpacked = _u(_header_field(header, b"size"))
            if kind == OP_CHUNK and unpacked is not None and unpacked > max(MAX_CHUNK_BYTES, data_len):
                raise InputFileError(f"{path}: chunk at byte {pos} claims {unpacked:,} bytes unpacked (damaged?)")
            if kind in counts:
                counts[kind] += 1
            if kind == OP_BAG_HEADER:
                pointers.append((pos, _u(_header_field(header, b"index_pos")) or 0))
                wanted = {OP_CHUNK: _u(_header_field(header, b"chunk_count")) or 0,
                          OP_CONNECTION: _u(_header_field(header, b"conn_count")) or 0}
            elif kind == OP_CHUNK_INFO:
                pointers.append((pos, _u(_header_field(header, b"chunk_pos")) or 0))
            starts.add(pos)
            pos += 8 + header_len + data_len
    for record, target in pointers:
        if target and target not in starts:
            raise InputFileError(f"{path}: record at byte {record} points at byte {target}, where no record "
                                 "starts (damaged index?)")
    if wanted[OP_CHUNK] > counts[OP_CHUNK] or wanted[OP_CONNECTION] > counts[OP_CONNECTION]:
        raise InputFileError(f"{path}: the bag header counts more chunks or connections than the file holds "
                             "(damaged?)")


def _header_field(header: bytes, name: bytes) -> bytes | None:
    """The value of a ROS 1 record header's field (fields: u32 length, then name=value)."""
    at = 0
    while at + 4 <= len(header):
        length = struct.unpack_from("<I", header, at)[0]
        field = header[at + 4:at + 4 + length]
        if field.startswith(name + b"="):
            return field[len(name) + 1:]
        at += 4 + length
    return None


def _u(raw: bytes | None) -> int | None:
    """A little-endian u32 or u64 field's value (None if absent or of another size)."""
    return int.from_bytes(raw, "little") if raw is not None and len(raw) in (4, 8) else None


def _parse_ros1(raw: bytes, path: Path) -> tuple[int, int, EventArray]:
    """The ROS 1 serialisation of one EventArray, as numpy."""
    pos = 12  # header: seq, stamp.sec, stamp.nsec
    (frame_len,) = struct.unpack_from("<I", raw, pos)
    pos += 4 + frame_len
    height, width, count = struct.unpack_from("<III", raw, pos)
    pos += 12
    if pos + count * _ROS1_EVENT.itemsize > len(raw):
        raise InputFileError(f"{path}: an EventArray message claims {count} events, more than it holds")
    ev = np.frombuffer(raw, _ROS1_EVENT, count=count, offset=pos)
    out = np.empty(count, dtype=EVENT_DTYPE)
    out["t"] = ev["sec"].astype(np.int64) * 1_000_000 + ev["nsec"].astype(np.int64) // 1000
    out["x"], out["y"], out["p"] = ev["x"], ev["y"], ev["p"] != 0
    return width, height, out


def _from_objects(events: Any) -> EventArray:
    out = np.empty(len(events), dtype=EVENT_DTYPE)
    out["t"] = [e.ts.sec * 1_000_000 + e.ts.nanosec // 1000 for e in events]
    out["x"] = [e.x for e in events]
    out["y"] = [e.y for e in events]
    out["p"] = [e.polarity for e in events]
    return out


def _ros1_message(events: EventArray, width: int, height: int, seq: int) -> bytes:
    ev = np.empty(len(events), dtype=_ROS1_EVENT)
    t = events["t"].astype(np.int64)
    ev["x"], ev["y"], ev["sec"], ev["nsec"], ev["p"] = events["x"], events["y"], t // 1_000_000, \
        (t % 1_000_000) * 1000, events["p"]
    stamp = int(t[-1]) if len(t) else 0
    head = struct.pack("<IIII", seq, stamp // 1_000_000, (stamp % 1_000_000) * 1000, 0)
    return head + struct.pack("<III", height, width, len(events)) + ev.tobytes()


def write_rosbag1(path: Path, events: EventArray, width: int, height: int) -> None:
    from rosbags.rosbag1 import Writer

    store = _typestore(ros2=False)
    path.unlink(missing_ok=True)
    with Writer(path) as writer:
        conn = writer.add_connection(TOPIC, ARRAY_TYPE, typestore=store)
        for seq, start in enumerate(range(0, len(events), EVENTS_PER_MESSAGE)):
            chunk = events[start : start + EVENTS_PER_MESSAGE]
            writer.write(conn, int(chunk["t"][-1]) * 1000, _ros1_message(chunk, width, height, seq))


def write_rosbag2(path: Path, events: EventArray, width: int, height: int) -> None:
    from rosbags.rosbag2 import Writer

    store = _typestore(ros2=True)
    Event, Array = store.types["dvs_msgs/msg/Event"], store.types[ARRAY_TYPE]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=8) as writer:
        conn = writer.add_connection(TOPIC, ARRAY_TYPE, typestore=store)
        for start in range(0, len(events), EVENTS_PER_MESSAGE):
            chunk = events[start : start + EVENTS_PER_MESSAGE]
            items = [Event(x=int(e["x"]), y=int(e["y"]), ts=Time(sec=int(e["t"]) // 1_000_000,
                                                                 nanosec=(int(e["t"]) % 1_000_000) * 1000),
                           polarity=bool(e["p"])) for e in chunk]
            last = int(chunk["t"][-1])
            msg = Array(header=Header(stamp=Time(sec=last // 1_000_000, nanosec=(last % 1_000_000) * 1000),
                                      frame_id=""), height=height, width=width, events=items)
            writer.write(conn, last * 1000, store.serialize_cdr(msg, ARRAY_TYPE))
