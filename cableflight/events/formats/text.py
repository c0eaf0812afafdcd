"""The RPG Event Camera Dataset text format: `t x y p` a line, t in seconds, `#` comments."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cableflight.errors import InputFileError
from cableflight.events.types import EventArray, Recording, make_events, validate_events

__all__ = ["read_text", "write_text"]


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


def read_text(path: Path) -> Recording:
    """Parse the whole file with numpy; on any bad line, report its number."""
    try:
        text = path.read_text(encoding="ascii")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{path}: not a text event file (byte {exc.start} is not ASCII)") from None
    lines = text.splitlines()
    body = [ln.split("#", 1)[0] for ln in lines]
    try:
        values = np.array(" ".join(body).split(), dtype=np.float64)
    except ValueError:
        number, why = _first_bad_line(lines)
        raise InputFileError(f"{path}: line {number}: {why}") from None
    if values.size % 4:
        number, why = _first_bad_line(lines)
        raise InputFileError(f"{path}: line {number}: {why}")
    table = values.reshape(-1, 4)
    xyp = table[:, 1:]
    if np.any(xyp != np.round(xyp)) or np.any(xyp[:, :2] < 0) or np.any((xyp[:, 2] != 0) & (xyp[:, 2] != 1)):
        number, why = _first_bad_line(lines)
        raise InputFileError(f"{path}: line {number}: {why}")
    if xyp.size and xyp[:, :2].max() > np.iinfo(np.uint16).max:
        raise InputFileError(f"{path}: pixel coordinate {int(xyp[:, :2].max())} does not fit 16 bits")
    width, height = _sensor_from_header(lines)
    t_us = np.round(table[:, 0] * 1e6).astype(np.int64)
    backwards = np.flatnonzero(t_us[1:] < t_us[:-1])
    if backwards.size:
        data_lines = [n for n, b in enumerate(body, start=1) if b.strip()]
        i = int(backwards[0]) + 1
        raise InputFileError(f"{path}: line {data_lines[i]}: time goes backwards ({table[i, 0]} s)")
    events = make_events(t_us, table[:, 1], table[:, 2], table[:, 3])
    validate_events(events, str(path), width, height)
    return Recording(events=events, width=width, height=height, format="text")
