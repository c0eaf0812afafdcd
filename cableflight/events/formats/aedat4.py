"""AEDAT 4.0 (iniVation DV): read and write event streams, with FlatBuffers and LZ4/Zstd as DV uses them.

Layout (../shared/facts/event-formats.md; checked against files dv-processing writes): the magic
`#!AER-DAT4.0\\r\\n`, a u32 length and an `IOHeader` FlatBuffer ("IOHE": compression, data-table position,
and DV's XML describing each stream: typeIdentifier EVTS, sizeX, sizeY, source), then packets `i32 stream
id, i32 size, payload`, each payload a size-prefixed `EventPacket` FlatBuffer ("EVTS", a vector of 16-byte structs
`{i64 t, i16 x, i16 y, bool on}`) compressed as the header says. Events are read as one numpy view per
packet. We write without a data table (position -1); DV's readers then scan the packets.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EVENT_DTYPE, EventArray, Recording

__all__ = ["MAGIC", "read_aedat4", "write_aedat4"]

MAGIC = b"#!AER-DAT4.0\r\n"
NONE, LZ4, LZ4_HIGH, ZSTD, ZSTD_HIGH = 0, 1, 2, 3, 4
_COMPRESSION_NAMES = {NONE: "NONE", LZ4: "LZ4", LZ4_HIGH: "LZ4_HIGH", ZSTD: "ZSTD", ZSTD_HIGH: "ZSTD_HIGH"}
_EVENT = np.dtype({"names": ["t", "x", "y", "on"], "formats": ["<i8", "<i2", "<i2", "u1"],
                   "offsets": [0, 8, 10, 12], "itemsize": 16})
PACKET_EVENTS = 20_000
MAX_RATIO = 255  # LZ4's largest compression ratio
MAX_PACKET_BYTES = 256 << 20  # a decompressed packet: far above DV's few MB


# ---- reading ---------------------------------------------------------------------------------------

def _field(buf: bytes, table: int, index: int) -> int | None:
    """The absolute position of a table's field `index`, or None when absent (FlatBuffers vtables)."""
    vtable = table - struct.unpack_from("<i", buf, table)[0]
    vt_size = struct.unpack_from("<H", buf, vtable)[0]
    slot = 4 + 2 * index
    if slot >= vt_size:
        return None
    offset = struct.unpack_from("<H", buf, vtable + slot)[0]
    return table + offset if offset else None


def _root(buf: bytes, identifier: bytes, where: str) -> int:
    if len(buf) < 8 or buf[4:8] != identifier:
        raise InputFileError(f"{where}: not a {identifier.decode()} FlatBuffer")
    return int(struct.unpack_from("<I", buf, 0)[0])


def _header(fh: IO[bytes], path: Path) -> tuple[int, str, int]:
    if fh.read(len(MAGIC)) != MAGIC:
        raise InputFileError(f"{path}: not an AEDAT 4.0 file")
    raw_len = fh.read(4)
    if len(raw_len) < 4:
        raise InputFileError(f"{path}: truncated header")
    declared = struct.unpack("<I", raw_len)[0]
    if declared > (left := bytes_left(fh)):
        raise InputFileError(f"{path}: truncated header (it declares {declared:,} bytes, the file has {left:,})")
    header = fh.read(declared)
    if len(header) < declared:
        raise InputFileError(f"{path}: truncated header ({len(header)} of {declared} bytes)")
    try:
        return _header_fields(header, f"{path}: header")
    except struct.error:  # an offset inside the header's FlatBuffer points outside it
        raise InputFileError(f"{path}: header: corrupt FlatBuffer (damaged or truncated file)") from None


def _header_fields(header: bytes, where: str) -> tuple[int, str, int]:
    """The IOHeader FlatBuffer's compression, info XML and data table position."""
    table = _root(header, b"IOHE", where)
    compression_at, table_at, info_at = (_field(header, table, i) for i in range(3))
    compression = struct.unpack_from("<i", header, compression_at)[0] if compression_at else NONE
    # Where DV's data table starts (it is not a packet); -1 when the file has none.
    data_table = struct.unpack_from("<q", header, table_at)[0] if table_at else -1
    info = ""
    if info_at is not None:
        string_at = info_at + struct.unpack_from("<I", header, info_at)[0]
        length = struct.unpack_from("<I", header, string_at)[0]
        info = header[string_at + 4 : string_at + 4 + length].decode("utf-8", errors="replace")
    return int(compression), info, int(data_table)


def _event_streams(info: str) -> dict[int, tuple[int | None, int | None]]:
    """Stream id -> (width, height) for every EVTS stream the XML describes."""
    streams: dict[int, tuple[int | None, int | None]] = {}
    for match in re.finditer(r'<node name="(\d+)" path="[^"]*outInfo/\d+/">(.*?)</node>\s*</node>', info, re.S):
        body = match.group(2)
        if ">EVTS<" not in body:
            continue
        size = [re.search(rf'key="{k}" type="int">(\d+)<', body) for k in ("sizeX", "sizeY")]
        streams[int(match.group(1))] = (int(size[0].group(1)) if size[0] else None,
                                        int(size[1].group(1)) if size[1] else None)
    return streams


def _decompress(payload: bytes, compression: int, where: str) -> bytes:
    # A damaged frame may claim any size: unpack no more than a packet can hold (LZ4 packs at most 255:1;
    # a DV packet is a few MB), and say so if it claims more.
    limit = min(max(len(payload) * MAX_RATIO, 1 << 20), MAX_PACKET_BYTES)
    try:
        if compression in (LZ4, LZ4_HIGH):
            import lz4.frame

            claimed = int(lz4.frame.get_frame_info(payload)["content_size"])
            if claimed > limit:
                raise InputFileError(f"{where}: a packet claims {claimed:,} bytes unpacked (damaged file?)")
            return bytes(lz4.frame.decompress(payload))
        if compression in (ZSTD, ZSTD_HIGH):
            import io

            import zstandard

            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(payload)) as reader:
                out = bytes(reader.read(limit + 1))
            if len(out) > limit:
                raise InputFileError(f"{where}: a packet unpacks to more than {limit:,} bytes (damaged file?)")
            return out
    except (RuntimeError, ValueError, zstd_error()) as exc:
        raise InputFileError(f"{where}: cannot decompress ({_COMPRESSION_NAMES.get(compression)}): {exc}") from None
    if compression != NONE:
        raise InputFileError(f"{where}: unknown compression {compression}")
    return payload


def bytes_left(fh: IO[bytes]) -> int:
    """Bytes from here to the end of the file: what a declared size may claim at most."""
    return os.fstat(fh.fileno()).st_size - fh.tell()


def zstd_error() -> type[Exception]:
    try:
        import zstandard

        return zstandard.ZstdError
    except ImportError:
        return RuntimeError


def _packet_events(buf: bytes, where: str) -> EventArray:
    if buf[8:12] == b"EVTS" and buf[4:8] != b"EVTS":  # size-prefixed, as DV writes them
        buf = buf[4:]
    table = _root(buf, b"EVTS", where)
    at = _field(buf, table, 0)
    if at is None:
        return np.empty(0, dtype=EVENT_DTYPE)
    vector = at + struct.unpack_from("<I", buf, at)[0]
    count = struct.unpack_from("<I", buf, vector)[0]
    if vector + 4 + count * _EVENT.itemsize > len(buf):
        raise InputFileError(f"{where}: event vector runs past the packet")
    raw = np.frombuffer(buf, _EVENT, count=count, offset=vector + 4)
    out = np.empty(count, dtype=EVENT_DTYPE)
    out["t"], out["x"], out["y"], out["p"] = raw["t"], raw["x"], raw["y"], raw["on"] != 0
    return out


def read_aedat4(path: Path) -> Recording:
    """Every event of the file's event streams (the first stream's size is the sensor's), time-ordered."""
    with path.open("rb") as fh:
        compression, info, data_table = _header(fh, path)
        streams = _event_streams(info)
        chunks = list(iter_packets(fh, path, compression, streams, data_table))
    width, height = next(iter(streams.values()), (None, None))
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    return Recording(events[np.argsort(events["t"], kind="stable")], width, height, "aedat4")


def iter_packets(fh: IO[bytes], path: Path, compression: int, streams: dict[int, tuple[int | None, int | None]],
                 data_table: int) -> Iterator[EventArray]:
    """The events of each packet of the event streams, in file order, from just after the header."""
    while True:
        offset = fh.tell()
        if 0 <= data_table <= offset:
            return
        head = fh.read(8)
        if len(head) < 8:
            if head:
                raise InputFileError(f"{path}: truncated packet header at byte {offset}")
            return
        stream, size = struct.unpack("<ii", head)
        if not 0 <= size <= (left := bytes_left(fh)):
            raise InputFileError(f"{path}: packet at byte {offset} declares {size:,} bytes, the file has "
                                 f"{left:,} (truncated file?)")
        payload = fh.read(size)
        if stream in streams or not streams:
            where = f"{path}: byte {offset}"
            unpacked = _decompress(payload, compression, where)
            try:
                events = _packet_events(unpacked, where)
            except struct.error:  # an offset inside the packet's FlatBuffer points outside it
                raise InputFileError(f"{where}: corrupt FlatBuffer (damaged or truncated file)") from None
            yield events


# ---- writing ---------------------------------------------------------------------------------------

def _info_xml(width: int, height: int, source: str, compression: int) -> str:
    return (
        '<dv version="2.0">\n  <node name="outInfo" path="/outInfo/">\n    <node name="0" path="/outInfo/0/">\n'
        f'      <attr key="compression" type="string">{_COMPRESSION_NAMES[compression]}</attr>\n'
        '      <attr key="originalModuleName" type="string">cableflight</attr>\n'
        '      <attr key="originalOutputName" type="string">events</attr>\n'
        '      <attr key="typeDescription" type="string">Array of events (polarity ON/OFF).</attr>\n'
        '      <attr key="typeIdentifier" type="string">EVTS</attr>\n'
        '      <node name="info" path="/outInfo/0/info/">\n'
        f'        <attr key="sizeX" type="int">{width}</attr>\n'
        f'        <attr key="sizeY" type="int">{height}</attr>\n'
        f'        <attr key="source" type="string">{source}</attr>\n'
        "      </node>\n    </node>\n  </node>\n</dv>\n")


def _header_buffer(info: str, compression: int) -> bytes:
    import flatbuffers

    b = flatbuffers.Builder(len(info) + 64)
    text = b.CreateString(info)
    b.StartObject(3)
    b.PrependInt32Slot(0, compression, -1)  # always stored (no default elision)
    b.PrependInt64Slot(1, -1, 0)
    b.PrependUOffsetTRelativeSlot(2, text, 0)
    b.Finish(b.EndObject(), file_identifier=b"IOHE")
    return bytes(b.Output())


def _packet_buffer(events: EventArray) -> bytes:
    import flatbuffers

    raw = np.zeros(len(events), dtype=_EVENT)
    raw["t"], raw["x"], raw["y"], raw["on"] = events["t"], events["x"], events["y"], events["p"]
    b = flatbuffers.Builder(len(raw) * _EVENT.itemsize + 64)
    b.StartVector(_EVENT.itemsize, len(raw), 8)
    b.head = b.head - raw.nbytes  # the structs, laid down in one copy (FlatBuffers writes back to front)
    b.Bytes[b.head : b.head + raw.nbytes] = raw.tobytes()
    vector = b.EndVector()
    b.StartObject(1)
    b.PrependUOffsetTRelativeSlot(0, vector, 0)
    # DV's packets are size-prefixed FlatBuffers (a u32 length before the root offset).
    b.FinishSizePrefixed(b.EndObject(), file_identifier=b"EVTS")
    return bytes(b.Output())


def write_aedat4(path: Path, events: EventArray, width: int, height: int, source: str = "cableflight",
                 compression: int = LZ4) -> None:
    """One event stream, in packets of PACKET_EVENTS, LZ4-compressed as DV writes by default."""
    with path.open("wb") as fh:
        writer = Aedat4Writer(fh, width, height, source, compression)
        for start in range(0, len(events), PACKET_EVENTS):
            writer.write(events[start : start + PACKET_EVENTS])


class Aedat4Writer:
    """Streams packets to an open file: for a recorder that appends as events arrive."""

    def __init__(self, fh: IO[bytes], width: int, height: int, source: str = "cableflight",
                 compression: int = LZ4) -> None:
        self._fh, self._compression = fh, compression
        header = _header_buffer(_info_xml(width, height, source, compression), compression)
        fh.write(MAGIC + struct.pack("<I", len(header)) + header)

    def write(self, events: EventArray) -> None:
        if len(events) == 0:
            return
        payload = _packet_buffer(events)
        if self._compression in (LZ4, LZ4_HIGH):
            import lz4.frame

            payload = lz4.frame.compress(payload)
        elif self._compression in (ZSTD, ZSTD_HIGH):
            import zstandard

            payload = zstandard.ZstdCompressor().compress(payload)
        self._fh.write(struct.pack("<ii", 0, len(payload)) + payload)
