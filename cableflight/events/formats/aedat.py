"""AEDAT 3.1 (cAER/libcaer) and AEDAT 2.0 (jAER) event files, read-only (see ../shared/facts/event-formats.md).

AEDAT 3.1: a text header ending `#!END-HEADER\\r\\n`, then packets, each a 28-byte little-endian header
(type, source, event size, timestamp offset, timestamp overflow, capacity, number, valid) and its events;
polarity packets (type 1) hold 8-byte events `uint32 data, int32 timestamp`: valid bit 0, polarity bit 1,
y = bits 2-16, x = bits 17-31, time = overflow << 31 | timestamp. Other packet types are skipped.
AEDAT 2.0: `#` header lines, then big-endian `int32 address, int32 timestamp` (us); for a DAVIS, bit 31 marks
APS/IMU and bit 10 specials (skipped), y = bits 22-30, x = bits 12-21, polarity bit 11. jAER puts the origin
bottom-left; events are flipped in y to the top-left origin the rest of the project uses. Whether x also
needs flipping (v2e's writer does it for a DAVIS346) is unverified, and not done.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EVENT_DTYPE, EventArray, Recording

__all__ = ["looks_like", "read_aedat2", "read_aedat31"]

AEDAT31_MAGIC, AEDAT2_MAGIC = b"#!AER-DAT3.1", b"#!AER-DAT2.0"
_END_HEADER = b"#!END-HEADER\r\n"
_PACKET_HEADER = np.dtype([("type", "<i2"), ("source", "<i2"), ("size", "<i4"), ("ts_offset", "<i4"),
                           ("ts_overflow", "<i4"), ("capacity", "<i4"), ("number", "<i4"), ("valid", "<i4")])
_POLARITY = np.dtype([("data", "<u4"), ("t", "<i4")])
_SENSORS = {"DAVIS346": (346, 260), "DAVIS240": (240, 180), "DVXPLORER": (640, 480), "DAVIS128": (128, 128),
            "DVS128": (128, 128), "DAVIS640": (640, 480)}


def _sensor_size(header: bytes) -> tuple[int | None, int | None]:
    text = header.decode("ascii", errors="replace").upper().replace(" ", "")
    for name, size in _SENSORS.items():
        if name in text:
            return size
    return None, None


def read_aedat31(path: Path) -> Recording:
    data = path.read_bytes()
    end = data.find(_END_HEADER)
    if end < 0:
        raise InputFileError(f"{path}: AEDAT 3.1 header has no #!END-HEADER line")
    width, height = _sensor_size(data[:end])
    pos, chunks = end + len(_END_HEADER), []
    while pos < len(data):
        if pos + _PACKET_HEADER.itemsize > len(data):
            raise InputFileError(f"{path}: truncated packet header at byte {pos}")
        h = np.frombuffer(data, _PACKET_HEADER, count=1, offset=pos)[0]
        size = int(h["size"]) * int(h["capacity"])
        body = pos + _PACKET_HEADER.itemsize
        if size < 0 or body + size > len(data):
            raise InputFileError(f"{path}: packet at byte {pos} runs past the end of the file (truncated?)")
        if h["type"] == 1 and h["size"] == _POLARITY.itemsize:
            chunks.append(_polarity_events(np.frombuffer(data, _POLARITY, count=int(h["number"]), offset=body),
                                           int(h["ts_overflow"])))
        pos = body + size
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    return Recording(events[np.argsort(events["t"], kind="stable")], width, height, "aedat3.1")


def _polarity_events(raw: np.ndarray, overflow: int) -> EventArray:
    valid = (raw["data"] & 1).astype(bool)
    raw = raw[valid]
    out = np.empty(len(raw), dtype=EVENT_DTYPE)
    out["t"] = (np.int64(overflow) << 31) | raw["t"].astype(np.int64)
    out["x"] = (raw["data"] >> 17) & 0x7FFF
    out["y"] = (raw["data"] >> 2) & 0x7FFF
    out["p"] = (raw["data"] >> 1) & 1
    return out


def read_aedat2(path: Path) -> Recording:
    data = path.read_bytes()
    pos = 0
    while pos < len(data) and data[pos : pos + 1] == b"#":
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise InputFileError(f"{path}: AEDAT 2.0 header line without an end")
        pos = nl + 1
    header = data[:pos]
    width, height = _sensor_size(header)
    if width is None or height is None:
        raise InputFileError(f"{path}: AEDAT 2.0 without a known '# AEChip:' (DAVIS346, DAVIS240...)")
    body = data[pos:]
    if len(body) % 8:
        raise InputFileError(f"{path}: {len(body) % 8} stray bytes at the end (truncated event at byte "
                             f"{pos + len(body) - len(body) % 8})")
    raw = np.frombuffer(body, dtype=[("a", ">u4"), ("t", ">u4")])
    dvs = (raw["a"] & 0x80000000 == 0) & (raw["a"] & 0x400 == 0)
    raw = raw[dvs]
    t = raw["t"].astype(np.int64)
    wraps = np.concatenate([[0], np.cumsum(np.diff(t) < -(1 << 31))])  # the 32-bit counter wrapped
    out = np.empty(len(raw), dtype=EVENT_DTYPE)
    out["t"] = t + (wraps << 32)
    out["x"] = (raw["a"] & 0x003FF000) >> 12
    out["y"] = (height - 1) - ((raw["a"] & 0x7FC00000) >> 22)  # bottom-left origin -> top-left
    out["p"] = (raw["a"] >> 11) & 1
    ok = (out["x"] < width) & (out["y"] < height)
    return Recording(out[ok], width, height, "aedat2")


def looks_like(head: bytes) -> str | None:
    if head.startswith(AEDAT31_MAGIC):
        return "aedat3.1"
    if head.startswith(AEDAT2_MAGIC):
        return "aedat2"
    return None

