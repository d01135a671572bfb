"""Session waits are woken by the samples themselves: ``wait_samples(n)`` ends at the n-th."""

from __future__ import annotations

import asyncio

import numpy as np

from continuum_wrench.experiments.session import SampleCollector, Session, SessionOptions


def _publish_samples(c: SampleCollector, k: int) -> None:
    for _ in range(k):
        c.publish("/timing", 0, {"arrival_ns": 0, "published_ns": 0, "seq": 0})


def test_a_collector_wait_resolves_at_exactly_the_nth_sample():
    async def body():
        c = SampleCollector()
        _publish_samples(c, 7)  # samples before the wait do not count
        three, five, none = c.after(3), c.after(5), c.after(0)
        assert none.done()
        _publish_samples(c, 2)
        assert not three.done()
        _publish_samples(c, 1)
        assert three.done() and not five.done()
        _publish_samples(c, 2)
        assert five.done()
        assert c._waits == []

    asyncio.run(body())


def test_a_cancelled_collector_wait_is_dropped():
    async def body():
        c = SampleCollector()
        fut = c.after(2)
        fut.cancel()
        _publish_samples(c, 2)  # no InvalidStateError on the cancelled future
        assert c._waits == []

    asyncio.run(body())


def test_wait_samples_returns_soon_after_the_nth_sample_on_the_virtual_clock():
    async def body():
        async with Session(SessionOptions(backend_url="sim://?clock=virtual")) as s:
            counts = []
            for n in (1, 50, 400):
                before = s._collector.samples
                await s.wait_samples(n)
                counts.append(s._collector.samples - before)
            win = await s.window(10)
        return counts, win

    counts, win = asyncio.run(asyncio.wait_for(body(), 60))
    # woken by the n-th sample: the loop runs on for at most a few cycles before the
    # waiting task resumes (it yields every few cycles), never for a polling period
    for n, got in zip((1, 50, 400), counts, strict=True):
        assert n <= got <= n + 16, counts
    assert win.n == 10 and np.all(np.isfinite(win.wrench))
