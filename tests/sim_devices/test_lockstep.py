"""The virtual clock (``sim://?clock=virtual``): the board in lockstep with the host gives
the same samples on a quiet and on a busy machine, and a lost sample does not stall it."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import numpy as np
import pytest

from continuum_wrench.actuation.registry import open_backend

#: a weight hung 0.3 s after the first sample (plant time counts from it)
SCENARIO = {
    "load": [
        {
            "kind": "weight",
            "mass_g": 30.0,
            "direction": [1.0, 0.0, 0.0],
            "probe_length_m": 0.025,
            "start_s": 0.3,
        }
    ]
}
N = 800


async def _read(url: str, n: int = N) -> tuple[np.ndarray, list[int], str]:
    """Read n samples; from the 100th, motion on and a slow ramp of setpoints written after
    every 4th sample read (the board applies each at a tick fixed by the ticks read)."""
    async with open_backend(url, scenario=SCENARIO) as b:
        samples = []
        for i in range(n):
            samples.append(await b.read_sample())
            if i == 100:
                await b.enable()
                start = np.array(b.last_setpoints_m)
            elif i > 100 and i % 4 == 0:
                await b.write_setpoints(start + 2e-6 * (i - 100), t_ns=samples[-1].stamp_ns)
        return np.array([s.counts for s in samples]), [s.seq for s in samples], b.clock


@pytest.mark.parametrize("url", ["sim://?clock=virtual", "sim+serial://?clock=virtual"])
@pytest.mark.slow
def test_the_same_samples_on_a_quiet_and_a_busy_machine(url):
    quiet, seqs, clock = asyncio.run(_read(url))
    busy_procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        busy, seqs_busy, _ = asyncio.run(_read(url))
    finally:
        for p in busy_procs:
            p.kill()
            p.wait()
    assert clock == "virtual"
    assert seqs == list(range(N)) and seqs_busy == seqs  # every tick, from the first
    assert np.array_equal(quiet, busy)
    # and the weight shows in it at the scenario's time (300 ticks after the first sample)
    before, after = quiet[250:290].mean(0), quiet[400:].mean(0)
    assert np.abs(after - before).max() > 3.0  # counts: 30 g at 100 counts/N moves cells


def test_lost_samples_do_not_stall_the_virtual_clock():
    """More samples in a row dropped on the board's side than the host grants ahead of a
    read: the host grants past them, one tick at a time after a silence."""

    async def body():
        async with open_backend("sim://?clock=virtual&process=0") as b:
            ls = b.lockstep
            granted = ls.granted
            while ls.granted == granted:  # up to a read that grants
                await b.read_sample()
            # from the first tick not granted yet (the board has not sent it) for longer than
            # the window: every grant of the reads before the gap runs into it
            lost = range(ls.granted + 1, ls.granted + ls.window + 2)
            b.emulator.drop_samples(set(lost))
            seqs = []
            while not seqs or seqs[-1] < lost.stop + 10:
                seqs.append((await b.read_sample()).seq)
            return lost, seqs, b.stats, ls.regrants

    lost, seqs, stats, regrants = asyncio.run(asyncio.wait_for(body(), 60))
    assert not set(lost) & set(seqs) and lost.stop in seqs
    assert stats.gaps == 1 and stats.lost_samples == len(lost)
    assert regrants >= 1


def test_close_wakes_a_reader_waiting_on_the_board():
    from continuum_wrench.errors import BackendError

    async def body():
        b = open_backend("sim://?clock=virtual&process=0")
        await b.open()
        b.emulator.stop()  # the board stops: nothing comes after what is in flight
        reader = asyncio.create_task(b.read_sample())
        for _ in range(500):  # loop turns, not time: take what was in flight
            await asyncio.sleep(0)
            if reader.done():
                reader.result()  # a sample sent before the board stopped
                reader = asyncio.create_task(b.read_sample())
        assert not reader.done()  # it waits for a board that will not answer
        await b.close()
        with pytest.raises(BackendError):
            await reader

    asyncio.run(asyncio.wait_for(body(), 10))
