"""A shared-memory ring of events between two processes: the event source writes, the estimator reads.

Single producer, single consumer. Events are copied in and out as whole numpy slices (no per-event work,
no pickling). The counters live in shared memory too and change only under a lock, which also orders the
data writes before the counter update on weakly ordered CPUs (the Jetson's ARM cores). When the reader
falls behind by more than the capacity, the writer overwrites the oldest events and counts them as
dropped: a burst costs old events, never memory or the writer's time.

The ring knows how far its stream is complete: every event up to `complete_through()` has been
written. An event at t says so for t - 1 (a source delivers in time order); a source that knows more (the
simulated camera has rendered its frame up to t; a replay has delivered its batch up to the batch's edge)
says so with its write, events or none. A reader that has nothing to do until the stream is complete
through some time t `wait_complete(t)`s: it leaves t in the header, and the writer that gets the stream
there sends one byte down a pipe the reader sleeps on. The estimator wakes once an update (when its time
has come in the stream), not once a batch, and at once: a polling reader (0.5 ms naps) woke 1000 times a
second and 0.45 ms late at the median, 2.4 ms at p99; and waiting for the next event after t, not for
the frame up to t, left the dry run's estimates a whole camera frame (5 ms) late.

A process killed while it holds the lock (the estimator, by SIGKILL or the OOM killer) leaves it held for
good: every wait on it is bounded (LOCK_TIMEOUT_S), a writer that meets a dead lock drops what it was given
and marks the ring broken, and the owner `renew()`s the lock when it restarts the reader.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import select
import time
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from cableflight.events.types import EVENT_DTYPE, EventArray, concat_events, copy_events

__all__ = ["EventRing", "RingHandle", "RingLockError", "RingStats"]

# int64s in the header: events written, read, dropped (all time); the time the stream is complete through;
# the time a waiting reader wants it complete through (NO_WAITER: none is waiting).
_WRITE, _READ, _DROPPED, _COMPLETE_T, _WAKE_AT_T = 0, 1, 2, 3, 4
_NO_WAITER = np.iinfo(np.int64).max
_NOTHING_YET = np.iinfo(np.int64).min
_HEADER_BYTES = 64
LOCK_TIMEOUT_S = 0.1  # the lock is held for a few counter updates: this long means its holder is gone


class RingLockError(RuntimeError):
    """The ring's lock could not be had: the process holding it stopped (the reader must be restarted)."""


@dataclass(frozen=True, slots=True)
class RingHandle:
    """What a child process needs to attach to the ring (picklable)."""

    name: str
    capacity: int
    lock: Any
    wake: Any  # the reading end of the wake-up pipe


@dataclass(frozen=True, slots=True)
class RingStats:
    written: int
    read: int
    dropped: int

    @property
    def backlog(self) -> int:
        return self.written - self.read


class EventRing:
    """Create with `EventRing.create(capacity)`; attach in another process with `EventRing.attach(handle)`."""

    def __init__(self, shm: shared_memory.SharedMemory, capacity: int, lock: Any, owner: bool, wake: Any,
                 wake_writer: Any = None) -> None:
        self._shm, self.capacity, self._lock, self._owner = shm, capacity, lock, owner
        self._wake, self._wake_writer = wake, wake_writer
        buf = shm.buf
        if buf is None:
            raise ValueError(f"shared memory {shm.name} is closed")
        self._counters = np.ndarray((5,), dtype=np.int64, buffer=buf[:40])
        self._events = np.ndarray((capacity,), dtype=EVENT_DTYPE, buffer=buf[_HEADER_BYTES:])
        self.broken = False  # a write met a dead lock: writes drop until renew()
        self._last_stats = RingStats(0, 0, 0)

    @classmethod
    def create(cls, capacity: int) -> EventRing:
        if capacity <= 0:
            raise ValueError(f"ring capacity must be positive, got {capacity}")
        size = _HEADER_BYTES + capacity * EVENT_DTYPE.itemsize
        shm = shared_memory.SharedMemory(create=True, size=size)
        wake, wake_writer = mp.get_context("spawn").Pipe(duplex=False)
        os.set_blocking(wake_writer.fileno(), False)  # a full pipe has wake-ups enough: the writer never waits
        ring = cls(shm, capacity, mp.get_context("spawn").Lock(), owner=True, wake=wake, wake_writer=wake_writer)
        ring._counters[:] = 0
        ring._counters[_COMPLETE_T] = _NOTHING_YET
        ring._counters[_WAKE_AT_T] = _NO_WAITER
        return ring

    @classmethod
    def attach(cls, handle: RingHandle) -> EventRing:
        return cls(shared_memory.SharedMemory(name=handle.name), handle.capacity, handle.lock, owner=False,
                   wake=handle.wake)

    @property
    def handle(self) -> RingHandle:
        return RingHandle(self._shm.name, self.capacity, self._lock, self._wake)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        if not self._lock.acquire(timeout=LOCK_TIMEOUT_S):
            raise RingLockError(f"event ring {self._shm.name}: lock not released in {LOCK_TIMEOUT_S:g} s")
        try:
            yield
        finally:
            self._lock.release()

    def renew(self) -> None:
        """Owner only, with no reader running: a fresh lock (the old one may have died held), the backlog
        skipped; what a new reader attaches to from `handle`."""
        if not self._owner:
            raise ValueError("only the ring's creator renews its lock")
        self._lock = mp.get_context("spawn").Lock()
        with self._locked():
            self._counters[_READ] = self._counters[_WRITE]
            self._counters[_WAKE_AT_T] = _NO_WAITER
        self._drain_wake()  # the old reader's unread wake-ups
        self.broken = False

    def stats(self) -> RingStats:
        """The counters (the last ones read, if the lock is dead)."""
        try:
            with self._locked():
                written, read, dropped = (int(v) for v in self._counters[:3])
        except RingLockError:
            return self._last_stats
        self._last_stats = RingStats(written, read, dropped)
        return self._last_stats

    def write(self, events: EventArray, complete_through_us: int | None = None) -> int:
        """Append events (oldest first), and say the stream is complete through complete_through_us if
        the source knows (else through the newest event's time, less one); returns how many events (older
        ones, or the oldest of these) were lost."""
        total = len(events)
        if self.broken:
            return total
        through = _NOTHING_YET if complete_through_us is None else complete_through_us
        try:
            if total:
                return self._write(events, max(through, int(events["t"][-1]) - 1))
            if through != _NOTHING_YET:
                with self._locked():
                    wake = self._complete_locked(through)
                self._wake_reader(wake)
            return 0
        except RingLockError:
            self.broken = True
            return total

    def _write(self, events: EventArray, through_us: int) -> int:
        total = len(events)
        skipped = max(0, total - self.capacity)  # only the newest `capacity` can be kept
        events = events[skipped:]
        n = len(events)
        with self._locked():
            # Reserve before copying: the reader must learn that old events are about to be overwritten
            # before the first byte of them is, or it could return half-overwritten ones.
            written, read = int(self._counters[_WRITE]), int(self._counters[_READ])
            start = written + skipped
            new_read = max(read, start + n - self.capacity)
            lost = (written - read) + total - (start + n - new_read)
            self._counters[_READ] = new_read
            self._counters[_DROPPED] += lost
        self._copy_in(start, events)
        with self._locked():
            self._counters[_WRITE] = start + n
            wake = self._complete_locked(through_us)
        self._wake_reader(wake)
        return lost

    def _complete_locked(self, through_us: int) -> bool:
        """(Under the lock, once the events are published.) The stream is complete through this time;
        whether a reader waits for that."""
        through_us = max(through_us, int(self._counters[_COMPLETE_T]))
        self._counters[_COMPLETE_T] = through_us
        wake = bool(through_us >= self._counters[_WAKE_AT_T])
        if wake:
            self._counters[_WAKE_AT_T] = _NO_WAITER  # one wake-up a wait
        return wake

    def _wake_reader(self, wake: bool) -> None:
        if wake and self._wake_writer is not None:
            with contextlib.suppress(BlockingIOError, OSError):  # full: the reader has wake-ups waiting
                os.write(self._wake_writer.fileno(), b"\0")

    def complete_through(self) -> int | None:
        """The time every event up to which has been written (None: nothing yet). Read it before the
        events (`read`): what it promises has been written by then."""
        with self._locked():
            through = int(self._counters[_COMPLETE_T])
        return None if through == _NOTHING_YET else through

    def read(self, max_events: int | None = None) -> EventArray:
        """Everything not read yet (a copy), oldest first, up to max_events. RingLockError if the writer
        died holding the lock."""
        with self._locked():
            written, start = int(self._counters[_WRITE]), int(self._counters[_READ])
        end = written if max_events is None else min(written, start + max_events)
        out = self._copy_out(start, end)
        with self._locked():
            # The writer may have lapped us while we copied: what it overwrote is not ours to return.
            now_read = int(self._counters[_READ])
            if now_read > start:
                out = out[min(now_read - start, len(out)):]
                start = now_read
            self._counters[_READ] = max(start + len(out), now_read)
        return out

    def _copy_in(self, start: int, events: EventArray) -> None:
        i = start % self.capacity
        first = min(len(events), self.capacity - i)
        copy_events(self._events[i : i + first], events[:first])
        copy_events(self._events[: len(events) - first], events[first:])

    def has_unread(self) -> bool:
        """Whether the writer has published events not read yet, without the lock: a hint for a polling
        reader (the counter may lag a write in progress; `read` takes the lock and is exact)."""
        return bool(self._counters[_WRITE] > self._counters[_READ])

    def wait_complete(self, t_us: int, timeout_s: float) -> bool:
        """Wait (at most timeout_s) until the stream is complete through t_us; True if it is. RingLockError
        if the writer died holding the lock."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._locked():
                if self._counters[_COMPLETE_T] >= t_us:
                    return True
                self._counters[_WAKE_AT_T] = t_us
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            select.select([self._wake.fileno()], [], [], remaining)
            self._drain_wake()  # a wake-up left from an earlier wait may have ended this one: look again

    def _drain_wake(self) -> None:
        fd = self._wake.fileno()
        while select.select([fd], [], [], 0)[0]:
            if not os.read(fd, 4096):
                return  # the writing end is closed

    def _copy_out(self, start: int, end: int) -> EventArray:
        n = max(0, end - start)
        i = start % self.capacity
        first = min(n, self.capacity - i)
        return concat_events([self._events[i : i + first], self._events[: n - first]])

    def close(self) -> None:
        """Detach; the creator also frees the memory."""
        del self._counters, self._events
        self._shm.close()
        for conn in (self._wake, self._wake_writer):
            if conn is not None:
                conn.close()
        if self._owner:
            self._shm.unlink()
