"""The RPG Event Camera Dataset text format: `t x y p` a line, t in seconds, `#` comments."""

from __future__ import annotations

from collections.abc import Iterator
from itertools import islice
from pathlib import Path

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EventArray, Recording, make_events, validate_events

__all__ = ["iter_text", "read_text", "text_resolution", "write_text"]


def write_text(path: Path, events: EventArray, width: int, height: int) -> None:
    """Write one event a line; the sensor size goes in a comment the reader understands."""
    with path.open("w", encoding="ascii") as fh:
        fh.write(f"# cableflight events: t[s] x y p; sensor {width} {height}\n")
        t_s = events["t"] / 1e6
        rows = np.column_stack([events["x"], events["y"], events["p"]]).astype(np.int64)
        lines = [f"{t:.6f} {x} {y} {p}\n" for t, (x, y, p) in zip(t_s.tolist(), rows.tolist(), strict=True)]
        fh.writelines(lines)


def _first_bad_line(lines: list[str]) -> tuple[int, str]:
    """The 1-based number and reason of the first line that is not `t x y p` (slow path, errors only)."""
    for number, line in enumerate(lines, start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != 4:
            return number, f"expected 4 fields 't x y p', got {len(fields)}"
        try:
            float(fields[0])
            x, y, p = (int(f) for f in fields[1:])
        except ValueError:
            return number, f"not numbers: {line.strip()[:60]!r}"
        if x < 0 or y < 0:
            return number, "negative pixel coordinate"
        if p not in (0, 1):
            return number, f"polarity must be 0 or 1, got {p}"
    return len(lines), "unexpected content"


def _sensor_from_header(lines: list[str]) -> tuple[int | None, int | None]:
    for line in lines[:20]:
        if line.startswith("#") and "sensor" in line:
            words = line.split("sensor", 1)[1].split()
            if len(words) >= 2 and words[0].isdigit() and words[1].isdigit():
                return int(words[0]), int(words[1])
    return None, None


def text_resolution(path: Path) -> tuple[int | None, int | None]:
    """The sensor size from the header comment (first lines only)."""
    with path.open("r", encoding="ascii", errors="replace") as fh:
        return _sensor_from_header(list(islice(fh, 20)))


def read_text(path: Path) -> Recording:
    """Parse the whole file with numpy, a block of lines at a time; on any bad line, report its number."""
    chunks = list(iter_text(path))
    events = np.concatenate(chunks) if chunks else make_events(*(np.zeros(0),) * 4)
    width, height = text_resolution(path)
    return Recording(events=events, width=width, height=height, format="text")


def iter_text(path: Path, block_lines: int = 1 << 19) -> Iterator[EventArray]:
    """The events, block_lines lines at a time (never the whole file in memory)."""
    width, height = text_resolution(path)
    offset, last_t = 0, None
    with path.open("r", encoding="ascii") as fh:
        while True:
            try:
                lines = list(islice(fh, block_lines))
            except UnicodeDecodeError:
                raise InputFileError(f"{path}: not a text event file (a non-ASCII byte after line {offset})") from None
            if not lines:
                return
            events = _parse_block(path, lines, offset, last_t, width, height)
            offset += len(lines)
            if len(events):
                last_t = int(events["t"][-1])
            yield events


def _parse_block(path: Path, lines: list[str], offset: int, last_t: int | None, width: int | None,
                 height: int | None) -> EventArray:
    """One block of lines (the first is line offset + 1) as events, checked as the whole file would be."""
    body = [ln.split("#", 1)[0] for ln in lines]
    try:
        values = np.array(" ".join(body).split(), dtype=np.float64)
    except ValueError:
        number, why = _first_bad_line(lines)
        raise InputFileError(f"{path}: line {offset + number}: {why}") from None
    if values.size % 4:
        number, why = _first_bad_line(lines)
        raise InputFileError(f"{path}: line {offset + number}: {why}")
    table = values.reshape(-1, 4)
    xyp = table[:, 1:]
    if np.any(xyp != np.round(xyp)) or np.any(xyp[:, :2] < 0) or np.any((xyp[:, 2] != 0) & (xyp[:, 2] != 1)):
        number, why = _first_bad_line(lines)
        raise InputFileError(f"{path}: line {offset + number}: {why}")
    if xyp.size and xyp[:, :2].max() > np.iinfo(np.uint16).max:
        raise InputFileError(f"{path}: pixel coordinate {int(xyp[:, :2].max())} does not fit 16 bits")
    t_us = np.round(table[:, 0] * 1e6).astype(np.int64)
    previous = np.concatenate([[t_us[0] if last_t is None else last_t], t_us[:-1]]) if t_us.size else t_us
    backwards = np.flatnonzero(t_us < previous)
    if backwards.size:
        data_lines = [n for n, b in enumerate(body, start=1) if b.strip()]
        i = int(backwards[0])
        raise InputFileError(f"{path}: line {offset + data_lines[i]}: time goes backwards ({table[i, 0]} s)")
    events = make_events(t_us, table[:, 1], table[:, 2], table[:, 3])
    validate_events(events, str(path), width, height)
    return events
