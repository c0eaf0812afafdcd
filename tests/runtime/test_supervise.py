"""The restart policy's backoff, and the newest-value mailbox."""

from __future__ import annotations

import asyncio

from cableflight.runtime.supervise import Mailbox, RestartPolicy


def test_backoff_doubles_caps_and_resets_after_a_stable_run() -> None:
    p = RestartPolicy(first_delay_s=0.5, max_delay_s=4.0, stable_s=30.0)
    assert [p.after_run(1.0) for _ in range(5)] == [0.5, 1.0, 2.0, 4.0, 4.0]
    assert p.after_run(60.0) == 0.5  # it had been healthy: start the backoff over
    limited = RestartPolicy(max_restarts=2)
    assert limited.after_run(0) is not None and limited.after_run(0) is not None and limited.after_run(0) is None


def test_mailbox_keeps_only_the_newest() -> None:
    async def body() -> None:
        box: Mailbox[int] = Mailbox()
        assert box.latest() is None
        box.put(1)
        box.put(2)
        assert await box.get() == 2 and box.replaced == 1
        waiter = asyncio.create_task(box.get())
        await asyncio.sleep(0.01)
        assert not waiter.done()  # nothing newer than what was taken
        box.put(3)
        assert await asyncio.wait_for(waiter, 1.0) == 3

    asyncio.run(body())
