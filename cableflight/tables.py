"""CSV tables with a fixed header (truth, attitude, estimates): read with line-numbered errors, write."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from cableflight.errors import InputFileError

__all__ = ["read_table", "write_table"]


def write_table(path: Path, header: Sequence[str], columns: Sequence[npt.ArrayLike], fmt: Sequence[str]) -> None:
    """Write columns under a header line; fmt gives a %-format per column."""
    data = np.column_stack([np.asarray(c, dtype=float) for c in columns]) if columns else np.zeros((0, 0))
    with path.open("w", encoding="ascii") as fh:
        fh.write(",".join(header) + "\n")
        if data.shape[0]:
            np.savetxt(fh, data, fmt=list(fmt), delimiter=",")


def read_table(path: Path, header: Sequence[str]) -> dict[str, npt.NDArray[np.float64]]:
    """Read a CSV whose first line is exactly `header`; every value must be a finite number."""
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: cannot read as a CSV table: {exc}") from None
    if not lines:
        raise InputFileError(f"{path}: empty file, expected the header {','.join(header)}")
    got = [h.strip() for h in lines[0].split(",")]
    if got != list(header):
        raise InputFileError(f"{path}: line 1: header must be {','.join(header)}, got {lines[0].strip()[:80]}")
    rows: list[list[float]] = []
    numbers: list[int] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != len(header):
            raise InputFileError(f"{path}: line {number}: expected {len(header)} values, got {len(fields)}")
        try:
            values = [float(f) for f in fields]
        except ValueError:
            raise InputFileError(f"{path}: line {number}: not a number in {line.strip()[:80]!r}") from None
        if not all(np.isfinite(values)):
            raise InputFileError(f"{path}: line {number}: values must be finite")
        rows.append(values)
        numbers.append(number)
    if not rows:
        raise InputFileError(f"{path}: no data rows under the header")
    table = np.array(rows)
    t = table[:, 0]
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = int(back[0]) + 1
        raise InputFileError(f"{path}: line {numbers[i]}: time must increase ({t[i]} after {t[i - 1]})")
    return {name: table[:, i] for i, name in enumerate(header)}
