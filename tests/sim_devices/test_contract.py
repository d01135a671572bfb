"""The backend contract: the same tests, unchanged, for every backend URL."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from sim_devices_kit import PRELOAD_N, run, sim_options

from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.messages import DeviceState, FaultCode
from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.errors import (
    BackendStateError,
    CommandError,
    DeviceFaultError,
)

N_GF = 9.80665e-3


def test_open_read_close(url):
    async def body():
        b = open_backend(url, **sim_options(url))
        assert b.state is LifecycleState.CLOSED
        with pytest.raises(BackendStateError):
            await b.read_sample()
        async with b:
            assert b.state is LifecycleState.CONNECTED
            assert b.device.state is DeviceState.DISABLED
            samples = [await b.read_sample() for _ in range(400)]
            assert b.state is LifecycleState.CONNECTED
        assert b.state is LifecycleState.CLOSED
        return b, samples

    b, samples = run(body())
    seqs = [s.seq for s in samples]
    assert all((b_ - a) % 65536 == 1 for a, b_ in itertools.pairwise(seqs))
    assert b.stats.gaps == 0 and b.stats.frame_errors == 0
    stamps = [s.stamp_ns for s in samples]
    assert stamps == sorted(stamps)
    assert all(s.counts.shape == (9,) and s.forces_n.shape == (9,) for s in samples)
    assert all(s.lost == 0 for s in samples)


def test_no_load_means_within_noise(url):
    if not url.startswith("sim"):
        pytest.skip("needs the simulator's truth")

    async def body():
        async with open_backend(url, **sim_options(url)) as b:
            return np.array([(await b.read_sample()).forces_n for _ in range(500)])

    f = run(body())
    mean, std = f.mean(axis=0), f.std(axis=0)
    # noise 0.5 gf per channel plus quantisation (1/200 N per count)
    sigma = math.hypot(0.5 * N_GF, 0.005 / math.sqrt(12))
    assert np.all(np.abs(mean - PRELOAD_N) < 5 * sigma / math.sqrt(500) + 1e-9)
    assert np.all(std < 2 * sigma) and np.all(std > 0.5 * sigma)


def test_commands_refused_until_enabled(url):
    async def body():
        async with open_backend(url, **sim_options(url)) as b:
            with pytest.raises(BackendStateError):
                await b.write_setpoints(np.zeros(9))
            await b.read_sample()

    run(body())


def test_enable_move_disable(url):
    target = 1e-4  # 0.1 mm

    async def body():
        async with open_backend(url, **sim_options(url)) as b:
            await b.read_sample()
            await b.enable()
            assert b.state is LifecycleState.ENABLED
            assert b.device.state is DeviceState.ENABLED
            with pytest.raises(CommandError):
                await b.write_setpoints([math.nan] + [0.0] * 8)
            with pytest.raises(CommandError):
                await b.write_setpoints([1.0] + [0.0] * 8)  # outside the 10 mm window
            start = b.device.positions_m or (0.0,) * 9
            # ramp at 5 mm/s, within the limits (20 mm/s, 2 m/s^2)
            x = np.array(start, dtype=float)
            goal = np.array(start) + target
            last = None
            for _ in range(100_000):  # bounded: 100 s of samples at 1 kHz
                s = await b.read_sample()
                if last is not None and s.stamp_ns - last < 4_000_000:
                    continue
                dt = 0.0 if last is None else (s.stamp_ns - last) / 1e9
                if dt:
                    x = np.minimum(goal, x + 0.005 * dt)
                sent = await b.write_setpoints(x, t_ns=s.stamp_ns)
                if sent:
                    last = s.stamp_ns
                if np.all(x >= goal) and sent:
                    break
            else:
                raise AssertionError("the 5 mm/s ramp did not reach its goal in 100 000 samples")
            for _ in range(300):
                await b.read_sample()
            moved = np.array(b.device.positions_m) - np.array(start)
            await b.disable()
            assert b.state is LifecycleState.CONNECTED
            assert b.device.state is DeviceState.DISABLED
            with pytest.raises(BackendStateError):
                await b.write_setpoints(goal)
            return moved

    moved = run(body())
    np.testing.assert_allclose(moved, target, atol=2e-6)


def test_setpoint_due_says_when_write_setpoints_sends(url):
    async def body():
        async with open_backend(url, **sim_options(url)) as b:
            await b.enable()
            period_ns = int(1e9 / b.config.rates.setpoint_rate_hz)
            start = np.array(b.device.positions_m or (0.0,) * 9)
            t0 = (await b.read_sample()).stamp_ns
            assert b.setpoint_due(t0)  # nothing sent yet
            assert await b.write_setpoints(start, t_ns=t0)
            for frac, due in ((0.5, False), (0.89, False), (0.91, True)):
                t = t0 + int(frac * period_ns)
                assert b.setpoint_due(t) is due
            # write_setpoints agrees: skipped inside the period, sent after it
            assert not await b.write_setpoints(start, t_ns=t0 + period_ns // 2)
            assert await b.write_setpoints(start, t_ns=t0 + period_ns)
            assert not b.setpoint_due(t0 + period_ns + period_ns // 2)
            # a move's goal goes out whatever the slot
            sent = b.stats.setpoints_sent
            t = t0 + period_ns + period_ns // 4
            assert await b.write_setpoints(start, t_ns=t, final=True)
            assert b.stats.setpoints_sent == sent + 1
            await b.disable()

    run(body())


@pytest.mark.realtime
def test_watchdog_disables_motion_until_reset(url):
    async def body():
        async with open_backend(url, **sim_options(url)) as b:
            await b.enable()
            b.suspend_heartbeat(0.2)  # the board's watchdog is 50 ms
            with pytest.raises(DeviceFaultError):
                # real time: a loaded host may read a second or more of backlog first
                for _ in range(5000):
                    await b.read_sample()
            assert b.state is LifecycleState.FAULT
            assert b.device.last_fault is not None
            assert b.device.last_fault.fault is FaultCode.HOST_HEARTBEAT_LOST
            # the fault message can arrive before the heartbeat that reports the state
            status = await b.wait_device_state(DeviceState.FAULT)
            assert status.fault is FaultCode.HOST_HEARTBEAT_LOST
            with pytest.raises(DeviceFaultError):
                await b.enable()
            with pytest.raises(DeviceFaultError):
                await b.write_setpoints(np.zeros(9))
            for _ in range(250):  # heartbeats resume; sensing never stopped
                await b.read_sample()
            assert b.device.state is DeviceState.FAULT  # still latched on the board
            await b.reset_fault()
            assert b.state is LifecycleState.CONNECTED
            assert b.device.state is DeviceState.DISABLED
            await b.enable()
            assert b.state is LifecycleState.ENABLED
            await b.disable()

    run(body())


def test_reopen(url):
    async def body():
        b = open_backend(url, **sim_options(url))
        for _ in range(2):
            async with b:
                await b.read_sample()
        assert b.state is LifecycleState.CLOSED

    run(body())
