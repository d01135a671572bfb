"""A reader that falls behind loses samples visibly (lost / gaps), never silently."""

from __future__ import annotations

import asyncio
import itertools

import pytest
from sim_devices_kit import IDEAL, SpringPlant, run

from continuum_wrench.actuation.backend import BackendConfig
from continuum_wrench.actuation.registry import open_backend


@pytest.mark.realtime
def test_slow_reader_sees_the_loss():
    async def body():
        b = open_backend(
            "sim://",
            plant_factory=SpringPlant,
            device_config=IDEAL,
            config=BackendConfig(queue_size=16),
        )
        async with b:
            await b.read_sample()
            await asyncio.sleep(0.2)  # the stall under test: ~200 samples arrive, 16 fit
            got = [await b.read_sample() for _ in range(40)]
        return b, got

    b, got = run(body())
    assert b.stats.queue_overruns > 0
    # Every jump in the sequence the reader sees is announced by that sample's ``lost``.
    for prev, s in itertools.pairwise(got):
        assert (s.seq - prev.seq - 1) % 65536 == s.lost
    assert sum(s.lost for s in got) > 0
    assert b.stats.lost_samples <= b.stats.queue_overruns
