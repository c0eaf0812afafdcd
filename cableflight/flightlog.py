"""The flight log: one JSON object per line (estimates, commands, telemetry, transitions), rotated by size.

Written so that a crash or `kill -9` loses at most the last `flush_interval_s` (default 0.5 s): records
are buffered in the process and handed to the kernel at least that often (what the kernel has survives
the process); an fsync every `sync_interval_s` bounds the loss on power failure too. A reader skips a
last line cut short by the kill and says how many lines it skipped.

A disk that refuses writes (full, or gone) never stops the flight: the log's writers are the control loop
and the cable feed, and the log is not what keeps the vehicle safe. The records it cannot take are counted
and dropped (nothing piles up in memory), and once a second the log tries a new file, which opens with a
`log_gap` record saying how many records were lost, over what span, and why.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from cableflight.logs import get_logger
from cableflight.retention import free_name, prune_oldest

__all__ = ["FlightLog", "LogContents", "read_flight_log"]

log = get_logger("cableflight.flightlog")
RETRY_S = 1.0  # a refused write: a new file tried this often


@dataclass
class _Gap:
    """Records lost since the disk refused a write."""

    since_s: float
    error: str
    lost: int = 0
    tried_s: float = 0.0


class FlightLog:
    """Append records to `directory/flight-<start>-<n>.jsonl`; a new file past `max_bytes`, the oldest files
    deleted while all of them pass `keep_bytes` (a full disk would stop the next flight's log)."""

    def __init__(self, directory: Path, max_bytes: int = 64 << 20, flush_interval_s: float = 0.5,
                 sync_interval_s: float = 5.0, clock: Any = time.monotonic, keep_bytes: int | None = None) -> None:
        self.directory = directory
        self.max_bytes, self.flush_interval_s, self.sync_interval_s = max_bytes, flush_interval_s, sync_interval_s
        self.keep_bytes = keep_bytes
        self._clock = clock
        self._stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self._index = 0
        self._opened: list[Path] = []
        self._file: IO[str] | None = None
        self._bytes = 0
        self._last_flush = self._last_sync = clock()
        self._gap: _Gap | None = None
        self._unflushed = 0  # records in the file's buffer, lost with it if the disk refuses the flush
        self.lost = 0  # records dropped because the disk refused them, over the log's life
        directory.mkdir(parents=True, exist_ok=True)
        self._open_next()

    @property
    def path(self) -> Path:
        return self._name(self._index)

    @property
    def files(self) -> list[Path]:
        """The files this log has written, oldest first (the directory may hold other flights' too)."""
        return [p for p in self._opened if p.exists()]

    def _name(self, index: int) -> Path:
        return self.directory / f"flight-{self._stamp}-{index:03d}.jsonl"

    def _open_next(self) -> None:
        if self._file is not None:
            self._close_file()
        _, self._index = free_name(self._name, self._index + 1)
        self._file = self.path.open("x", encoding="utf-8", buffering=1 << 16)
        self._opened.append(self.path)
        self._bytes = 0
        if self.keep_bytes is not None:
            prune_oldest(self.directory, "flight-*.jsonl", self.keep_bytes, {self.path})

    def write(self, kind: str, **fields: Any) -> None:
        """One record; `t_s` (the log's clock) and `kind` are added. NaN and inf are written as null."""
        now = self._clock()
        if self._gap is not None and not self._recovered(now):
            self._gap.lost += 1
            self.lost += 1
            return
        if self._file is None:
            raise ValueError(f"flight log {self.path} is closed")
        record = {"t_s": round(now, 6), "kind": kind, **{k: _finite(v) for k, v in fields.items()}}
        line = json.dumps(record, default=_jsonable, allow_nan=False) + "\n"
        self._unflushed += 1
        try:
            self._file.write(line)
        except OSError as exc:
            self._refused(exc, now)
            return
        self._bytes += len(line)
        if now - self._last_flush >= self.flush_interval_s:
            self.flush(sync=now - self._last_sync >= self.sync_interval_s)
        if self._bytes >= self.max_bytes and self._gap is None:
            self._open_next()

    def flush(self, sync: bool = False) -> None:
        """Hand buffered records to the kernel (survives kill -9); with sync, to the disk (survives power loss)."""
        if self._file is None or self._gap is not None:
            return
        try:
            self._file.flush()
            if sync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            self._refused(exc, self._clock())
            return
        self._unflushed = 0
        self._last_flush = self._clock()
        if sync:
            self._last_sync = self._last_flush

    @property
    def failing(self) -> bool:
        """The disk refuses the log's writes (records are being dropped)."""
        return self._gap is not None

    def _refused(self, exc: OSError, now: float) -> None:
        """The disk refused: what the file's buffer held is lost with it (its tail line may be cut, which
        the reader skips); from here records are counted, not kept."""
        if self._gap is None:
            self._gap = _Gap(since_s=now, error=exc.strerror or type(exc).__name__, tried_s=now)
            log.warning("flight_log_refused", file=str(self.path), error=self._gap.error)
        self._gap.lost += self._unflushed
        self.lost += self._unflushed
        self._unflushed = 0
        self._abandon()

    def _abandon(self) -> None:
        if self._file is not None:
            with contextlib.suppress(OSError):
                self._file.close()  # the buffer's flush fails again; the descriptor is closed regardless
            self._file = None

    def _recovered(self, now: float) -> bool:
        """Once a second while refused: a new file that takes the gap's record, else still refused."""
        gap = self._gap
        assert gap is not None
        if now - gap.tried_s < RETRY_S:
            return False
        gap.tried_s = now
        try:
            self._open_next()
            assert self._file is not None
            self._file.write(json.dumps({"t_s": round(now, 6), "kind": "log_gap", "lost": gap.lost,
                                         "since_s": round(gap.since_s, 6), "error": gap.error}) + "\n")
            self._file.flush()
            self._unflushed = 0
        except OSError:
            path = self.path
            self._abandon()
            with contextlib.suppress(OSError):
                path.unlink()  # an empty try, not a log
            return False
        log.warning("flight_log_resumed", file=str(self.path), lost=gap.lost, after_s=round(now - gap.since_s, 3))
        self._gap = None
        self._last_flush = now
        return True

    def fileno(self) -> int:
        """The current file's descriptor (for an fsync in a thread); ValueError while none is open."""
        if self._file is None:
            raise ValueError(f"flight log {self.path} is closed")
        return self._file.fileno()

    def _close_file(self) -> None:
        if self._file is None:
            return
        self.flush(sync=True)
        self._abandon()

    def close(self) -> None:
        if self._file is not None:
            self._close_file()


def _jsonable(value: Any) -> Any:
    """numpy scalars and arrays, enums, and non-finite floats (as null) in a JSON record."""
    if hasattr(value, "tolist"):
        return _finite(value.tolist())
    if hasattr(value, "value"):
        return value.value
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


@dataclass(frozen=True, slots=True)
class LogContents:
    records: list[dict[str, Any]]
    skipped_lines: int
    files: list[Path]


def read_flight_log(path: Path | Sequence[Path]) -> LogContents:
    """Every record of every file in a directory (or of one file, or of the files given), in order; cut or
    corrupt lines are skipped and counted."""
    files = _log_files(path) if isinstance(path, Path) else list(path)
    records, skipped = [], 0
    for file in files:
        for line in _lines(file):
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                skipped += 1
    return LogContents(records, skipped, files)


def _log_files(path: Path) -> list[Path]:
    """A directory's flight-log files in order, or the one file named."""
    return sorted(path.glob("flight-*.jsonl")) if path.is_dir() else [path]


def _lines(path: Path) -> Iterator[str]:
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.strip():
                yield line
