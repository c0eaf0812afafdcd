"""Recording a flight: the raw events as AEDAT 4.0 and the attitude they were seen with, rotated by size.

Files go to `directory` as `rec-<UTC start>-<n>.aedat4` with a matching `rec-<UTC start>-<n>.attitude.csv`
(`t_s,roll_rad,pitch_rad,yaw_rad`, B in W, camera time), the form `cableflight estimate --attitude` reads,
so any part of a flight replays offline. A start never overwrites an earlier one's files; with keep_bytes
the oldest recordings go once all of them pass it. Packets are handed to the kernel as they are written, so a crash
loses at most the packet being formed. A disk that refuses a write (full, gone) stops the recording, never the
flight (the recorder is called from the event intake): events are counted as lost, and once a second a new pair
of files is tried.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

from cableflight.events.formats.aedat4 import LZ4, Aedat4Writer
from cableflight.events.types import EventArray
from cableflight.logs import get_logger
from cableflight.retention import free_name, prune_oldest

__all__ = ["Recorder"]

log = get_logger("cableflight.recorder")
RETRY_S = 1.0  # a refused write: a new pair of files tried this often


class Recorder:
    def __init__(self, directory: Path, width: int, height: int, max_bytes: int = 512 << 20,
                 source: str = "DAVIS346", keep_bytes: int | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.directory, self.width, self.height = directory, width, height
        self._clock = clock
        self.max_bytes, self.source, self.keep_bytes = max_bytes, source, keep_bytes
        directory.mkdir(parents=True, exist_ok=True)
        self._stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self._index = 0
        self._events_fh: IO[bytes] | None = None
        self._attitude_fh: IO[str] | None = None
        self._writer: Aedat4Writer | None = None
        self.files: list[Path] = []
        self.lost_events = 0  # events a refusing disk did not take
        self._refused_at: float | None = None  # monotonic, when the disk last refused
        self._open_next()

    def _open_next(self) -> None:
        self._close_files()
        events_path, self._index = free_name(lambda i: self.directory / f"rec-{self._stamp}-{i:03d}.aedat4",
                                             self._index + 1)
        attitude_path = events_path.with_suffix(".attitude.csv")
        self._events_fh = events_path.open("xb")
        self._writer = Aedat4Writer(self._events_fh, self.width, self.height, self.source, LZ4)
        # Long-lived handles owned by the recorder and closed by it (a context manager cannot span calls).
        self._attitude_fh = attitude_path.open("w", encoding="ascii")
        self._attitude_fh.write("t_s,roll_rad,pitch_rad,yaw_rad\n")
        self.files.append(events_path)
        if self.keep_bytes is not None:
            prune_oldest(self.directory, "rec-*", self.keep_bytes, {events_path, attitude_path})

    def events(self, events: EventArray) -> None:
        """Append a batch (one AEDAT 4.0 packet); a new file once this one passes max_bytes."""
        if len(events) == 0 or not self._writing():
            self.lost_events += len(events)
            return
        assert self._writer is not None and self._events_fh is not None
        try:
            self._writer.write(events)
            self._events_fh.flush()
            if self._events_fh.tell() >= self.max_bytes:
                self._open_next()
        except OSError as exc:
            self.lost_events += len(events)
            self._refused(exc)

    def attitude(self, t_us: int, roll: float, pitch: float, yaw: float) -> None:
        if self._attitude_fh is None or self._refused_at is not None:
            return
        try:
            self._attitude_fh.write(f"{t_us / 1e6:.6f},{roll:.6f},{pitch:.6f},{yaw:.6f}\n")
        except OSError as exc:
            self._refused(exc)

    def _writing(self) -> bool:
        """Files open to write to; while the disk refuses, a new pair tried once a second."""
        if self._refused_at is None:
            return self._writer is not None
        if self._clock() - self._refused_at < RETRY_S:
            return False
        try:
            self._open_next()
        except OSError as exc:
            self._refused(exc)
            return False
        log.warning("recording_resumed", file=str(self.files[-1]), lost_events=self.lost_events)
        self._refused_at = None
        return True

    def _refused(self, exc: OSError) -> None:
        if self._refused_at is None:
            log.warning("recording_refused", file=str(self.files[-1]) if self.files else None,
                        error=exc.strerror or type(exc).__name__)
        self._refused_at = self._clock()
        self._close_files(refused=True)

    def _close_files(self, refused: bool = False) -> None:
        """Close the pair; after a refused write its buffer's flush fails again (the descriptor is closed
        regardless), so then the error is not raised."""
        for fh in (self._events_fh, self._attitude_fh):
            if fh is not None:
                with contextlib.suppress(OSError) if refused else contextlib.nullcontext():
                    fh.close()
        self._events_fh = self._attitude_fh = None
        self._writer = None

    def close(self) -> None:
        self._close_files()
