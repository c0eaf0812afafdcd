"""The shared-memory event ring: order, wrap-around, drop-oldest, and a real second process."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cableflight.events.ring import EventRing, RingHandle
from cableflight.events.types import EVENT_DTYPE


def _events(start: int, n: int) -> np.ndarray:
    e = np.zeros(n, dtype=EVENT_DTYPE)
    e["t"] = np.arange(start, start + n)
    e["x"] = e["t"] % 346
    e["y"] = e["t"] % 260
    e["p"] = e["t"] % 2
    return e


@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 64), ops=st.lists(st.tuples(st.booleans(), st.integers(0, 80)), max_size=30))
def test_reads_return_the_newest_unread_in_order_and_count_the_rest(capacity: int,
                                                                   ops: list[tuple[bool, int]]) -> None:
    ring = EventRing.create(capacity)
    try:
        written, got = 0, []
        for is_write, n in ops:
            if is_write:
                ring.write(_events(written, n))
                written += n
            else:
                got.append(ring.read(n or None))
        got.append(ring.read())
        t = np.concatenate([g["t"] for g in got]) if got else np.empty(0)
        assert np.all(np.diff(t) > 0)  # oldest first, no repeats
        stats = ring.stats()
        assert stats.written == written and len(t) + stats.dropped == written  # every event read or counted
        if len(t):
            assert t[-1] == written - 1  # the newest always survives
        np.testing.assert_array_equal(np.concatenate(got) if got else _events(0, 0), _events(0, written)[t])
    finally:
        ring.close()


def _producer(handle: RingHandle, total: int, chunk: int) -> None:
    ring = EventRing.attach(handle)
    for start in range(0, total, chunk):
        ring.write(_events(start, min(chunk, total - start)))
    ring.close()


def test_across_processes_nothing_is_corrupted() -> None:
    ring = EventRing.create(5000)
    try:
        ctx = mp.get_context("spawn")
        proc = ctx.Process(target=_producer, args=(ring.handle, 300_000, 1000))
        proc.start()
        chunks = []
        while proc.is_alive() or ring.stats().backlog:
            chunks.append(ring.read())
        proc.join()
        chunks.append(ring.read())
        got = np.concatenate(chunks)
        assert np.all(np.diff(got["t"]) > 0)
        # Whatever arrived is exactly what was written at those positions (no torn copies).
        np.testing.assert_array_equal(got, _events(0, 300_000)[got["t"]])
        assert len(got) + ring.stats().dropped == 300_000
    finally:
        ring.close()


def _hold_the_lock_forever(handle: RingHandle, held: Any) -> None:
    handle.lock.acquire()
    held.set()
    time.sleep(60)


def test_a_reader_killed_holding_the_lock_costs_events_not_the_writer_and_renew_recovers() -> None:
    ring = EventRing.create(1000)
    try:
        ctx = mp.get_context("spawn")
        held = ctx.Event()
        proc = ctx.Process(target=_hold_the_lock_forever, args=(ring.handle, held))
        proc.start()
        assert held.wait(30)
        os.kill(proc.pid, signal.SIGKILL)  # SIGKILL runs no clean-up: the lock stays held for good
        proc.join(5)
        started = time.monotonic()
        assert ring.write(_events(0, 10)) == 10 and ring.broken  # dropped, and said so ...
        assert ring.write(_events(10, 10)) == 10  # ... at once from then on
        assert time.monotonic() - started < 1.0  # the writer (the daemon's event loop) never hangs
        ring.stats()  # the last known counters, not a hang
        ring.renew()  # what the worker's restart does
        assert not ring.broken and ring.write(_events(20, 5)) == 0
        np.testing.assert_array_equal(ring.read()["t"], np.arange(20, 25))
    finally:
        ring.close()


def _wait_then_read(handle: RingHandle, through_us: int, out: Any) -> None:
    ring = EventRing.attach(handle)
    woke = ring.wait_complete(through_us, 60.0)
    complete = ring.complete_through()
    out.put((woke, complete, ring.read()["t"].tolist()))
    ring.close()


def test_a_waiting_reader_in_another_process_wakes_when_the_stream_is_complete_through_its_time() -> None:
    ring = EventRing.create(1000)
    try:
        assert ring.complete_through() is None and not ring.wait_complete(-1, 0.0)  # nothing yet
        ring.write(_events(0, 5))  # events 0..4: complete through 3 (more at 4 may follow)
        assert ring.complete_through() == 3
        assert ring.wait_complete(3, 0.0) and not ring.wait_complete(4, 0.0)
        ring.write(_events(0, 0), complete_through_us=4)  # the source knows better: through 4, no events
        assert ring.complete_through() == 4
        ring.read()
        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        proc = ctx.Process(target=_wait_then_read, args=(ring.handle, 9, out))
        proc.start()
        # The reader leaves the time it waits for in the header: wait until it is asleep on it, then write
        # a batch that does not complete the stream through it, and one that does.
        while ring._counters[4] != 9:  # the header field the writer reads
            time.sleep(0.001)
        ring.write(_events(5, 5))  # newest 9: complete through 8 only, no wake-up
        assert ring._counters[4] == 9  # still waiting
        ring.write(_events(10, 0), complete_through_us=9)
        woke, complete, got = out.get(timeout=60)
        proc.join(30)
        assert woke and complete == 9 and got == list(range(5, 10))
    finally:
        ring.close()
