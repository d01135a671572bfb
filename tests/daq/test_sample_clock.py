"""The per-sample stamp: device sample time on the system clock (minimum-delay filter)."""

from __future__ import annotations

import itertools
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.daq.sample_clock import SEQ_MODULUS, SampleClock, wall_offset_ns

PERIOD = 1_000_000  # 1 kHz
WALL = 1_800_000_000 * 10**9  # an epoch time in 2027


def test_batches_that_share_an_arrival_get_one_stamp_each() -> None:
    clock = SampleClock(PERIOD, wall_offset=WALL)
    stamps = []
    # 28 samples read at once share one arrival (the host read a batch), every 28 ms
    for k in range(28 * 40):
        batch_end = (k // 28 + 1) * 28 - 1
        arrival = 5_000_000_000 + batch_end * PERIOD + 120_000
        stamps.append(clock.stamp(k % SEQ_MODULUS, arrival))
    assert len(set(stamps)) == len(stamps)
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # once the filter has seen the batch's last sample (the one with the least delay) the
    # stamps are the device times, a period apart, on the system clock
    tail = stamps[56:]
    assert {b - a for a, b in itertools.pairwise(tail)} == {PERIOD}
    assert stamps[-1] == WALL + 5_000_000_000 + (28 * 40 - 1) * PERIOD + 120_000


def test_the_sequence_wraps_without_a_reset_and_a_restart_is_counted() -> None:
    clock = SampleClock(PERIOD, wall_offset=0)
    seqs = [SEQ_MODULUS - 2, SEQ_MODULUS - 1, 0, 1]
    stamps = [clock.stamp(s, 10 * PERIOD + i * PERIOD) for i, s in enumerate(seqs)]
    assert [b - a for a, b in itertools.pairwise(stamps)] == [PERIOD] * 3
    assert clock.quality().resets == 0
    again = clock.stamp(0, 20 * PERIOD)  # the board started again
    assert again > stamps[-1]
    assert clock.quality().resets == 1


def test_a_gap_in_the_sequence_keeps_the_device_time() -> None:
    clock = SampleClock(PERIOD, wall_offset=0)
    a = clock.stamp(10, 1_000 * PERIOD)
    b = clock.stamp(15, 1_005 * PERIOD)  # four samples lost on the link
    assert b - a == 5 * PERIOD


@settings(max_examples=25, deadline=None)
@given(
    offset=st.integers(0, 10**12),
    drift_ppm=st.floats(-150.0, 150.0),
    max_delay=st.integers(0, 3_000_000),
    seed=st.integers(0, 2**32 - 1),
)
def test_stamps_follow_the_device_within_the_delay_and_drift(
    offset: int, drift_ppm: float, max_delay: int, seed: int
) -> None:
    import random

    rng = random.Random(seed)
    clock = SampleClock(PERIOD, drift_ppm=200.0, wall_offset=WALL)
    host_period = PERIOD * (1.0 + drift_ppm * 1e-6)  # the device's period on the host clock
    prev = None
    n = 2500
    for k in range(n):
        true = offset + k * host_period
        # a delay of at most max_delay; every 50th sample sees the link's smallest delay
        delay = 0 if k % 50 == 0 else rng.randint(0, max_delay)
        got = clock.stamp(k % SEQ_MODULUS, round(true + delay))
        if prev is not None:
            assert got > prev
        prev = got
        if k >= 50:
            err = got - WALL - true
            # the stamp is never later than the arrival; once two blocks have given the
            # slope it is never further behind the true sample time than the drift between
            # two least-delay samples (before that: than the drift over two blocks)
            assert err <= delay + 1
            learnt = k >= 2 * clock.block + 50
            span = 50 if learnt else 2 * clock.block + 50
            assert err >= -abs(drift_ppm) * 1e-6 * PERIOD * span - 2_000
    q = clock.quality()
    assert q.samples == n and q.resets == 0 and q.method == "min-delay"
    # the apparent delay holds the link's and, while the slope is learnt, the filter's lag
    lag = abs(drift_ppm) * 1e-6 * PERIOD * 2 * clock.block
    assert 0 <= q.delay_p50_ns <= q.delay_p99_ns <= q.delay_max_ns <= max_delay + lag + 2_000


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="period_ns"):
        SampleClock(0)
    with pytest.raises(ValueError, match="drift_ppm"):
        SampleClock(PERIOD, drift_ppm=-1.0)


def test_the_wall_offset_puts_monotonic_stamps_on_the_system_clock() -> None:
    off = wall_offset_ns()
    assert abs(time.monotonic_ns() + off - time.time_ns()) < 50_000_000
    clock = SampleClock(PERIOD)
    s = clock.stamp(0, time.monotonic_ns())
    assert abs(s - time.time_ns()) < 1_000_000_000


def test_a_stall_of_the_host_does_not_lift_the_stamps() -> None:
    """Samples 2000-3199 are read in one burst after a 1.2 s stall (each waited up to
    1.2 s): their stamps stay at their device times, within the link's normal delay."""
    clock = SampleClock(PERIOD, wall_offset=0)
    worst = 0
    for k in range(6000):
        true = 10**9 + k * PERIOD
        arrival = true + 50_000  # the link's delay
        if 2000 <= k < 3200:
            arrival = 10**9 + 3200 * PERIOD + 50_000  # read in one burst after the stall
        got = clock.stamp(k % SEQ_MODULUS, arrival)
        if k >= 1100:
            worst = max(worst, abs(got - true - 50_000))
    assert worst <= 20_000, worst  # 20 us; a stall's block lifted it by 670 ms before
