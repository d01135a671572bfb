"""Injected faults are detected within the documented bound (docs/protocol.md, "Faults").

Bounds are in samples counted from the first sample the fault affects (the device's
``injection_log`` records that sequence number), never in wall-clock time.
"""

from __future__ import annotations

import numpy as np
import pytest
from sim_devices_kit import IDEAL, SpringPlant, run

from continuum_wrench.actuation.backend import BackendConfig
from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.messages import DeviceState, FaultCode
from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.errors import (
    BackendUnavailableError,
    DeviceFaultError,
    DisconnectedError,
    HeartbeatTimeoutError,
    UnknownKeyError,
)
from continuum_wrench.sim_backend.devices.faults import FaultPlan

SIM = ["sim://", "sim+serial://"]
STUCK_WINDOW = BackendConfig().stuck_window
# heartbeat timeout 50 samples + heartbeat period 10 + margin 5 (docs/protocol.md)
HEARTBEAT_BOUND = 65


def backend(url, **kw):
    kw.setdefault("plant_factory", SpringPlant)
    kw.setdefault("device_config", IDEAL)
    return open_backend(url, **kw)


async def read_until(b, predicate, limit):
    """Read samples until predicate(sample); returns (sample, samples read)."""
    for k in range(1, limit + 1):
        s = await b.read_sample()
        if predicate(s):
            return s, k
    raise AssertionError(f"not detected within {limit} samples")


@pytest.mark.parametrize("url", SIM)
def test_dropped_samples_reported_by_the_next_sample(url):
    async def body():
        async with backend(url) as b:
            await b.read_sample()
            # 20 past the board's next sample (the host may still hold a backlog from open)
            first = (b.emulator.seq + 20) % 65536
            b.emulator.drop_samples({first, first + 1, first + 2})
            s, _ = await read_until(b, lambda s: s.lost > 0, 200)
            assert s.seq == (first + 3) % 65536  # the very next sample: bound 1
            assert s.lost == 3
            assert b.stats.gaps == 1 and b.stats.lost_samples == 3

    run(body())


@pytest.mark.parametrize("url", SIM)
def test_saturated_channel_flagged_at_once(url):
    async def body():
        async with backend(url) as b:
            await b.read_sample()
            b.emulator.inject("saturate", 4)
            s, _ = await read_until(b, lambda s: s.saturated[4], 200)
            start = b.emulator.model.injection_log[-1][0]
            assert s.seq == start  # bound: the first affected sample
            assert s.counts[4] == 4095 and not s.saturated[[0, 1, 2, 3, 5, 6, 7, 8]].any()

    run(body())


@pytest.mark.parametrize("url", SIM)
def test_stuck_channel_flagged_within_window(url):
    async def body():
        async with backend(url) as b:
            await b.read_sample()
            b.emulator.inject("stuck", 2)
            s, _ = await read_until(b, lambda s: s.stuck[2], 2 * STUCK_WINDOW + 100)
            start = b.emulator.model.injection_log[-1][0]
            assert (s.seq - start) % 65536 <= STUCK_WINDOW
            assert not s.stuck[[0, 1, 3, 4, 5, 6, 7, 8]].any()

    run(body())


@pytest.mark.parametrize("url", SIM)
def test_missing_device_heartbeat(url):
    async def body():
        async with backend(url) as b:
            await b.read_sample()
            b.emulator.inject("heartbeat_gap", float("inf"))
            last = None
            with pytest.raises(HeartbeatTimeoutError):
                for _ in range(5000):
                    last = (await b.read_sample()).seq
            start = b.emulator.model.injection_log[-1][0]
            assert last is not None and (last - start) % 65536 <= HEARTBEAT_BOUND
            assert b.state is LifecycleState.FAULT
            # samples keep coming: sensing goes on in FAULT
            await b.read_sample()

    run(body())


@pytest.mark.parametrize("url", [f"{u}?clock=virtual" for u in SIM])
def test_late_heartbeat_within_timeout_is_counted_not_fatal(url):
    """On the virtual clock: a heartbeat 40 ms after the last (the 30 ms gap, then the 10 ms
    period) is late (over half the 50 ms timeout) and not fatal. On real time the host's
    receive times decide, and a busy machine that delivers the link's bytes in bursts
    shortens the gap it sees below half the timeout (0 late heartbeats, CI 19)."""

    async def body():
        async with backend(url) as b:
            await b.read_sample()
            b.emulator.inject("heartbeat_gap", 0.030)
            for _ in range(150):
                await b.read_sample()
            assert b.state is LifecycleState.CONNECTED
            assert b.stats.late_heartbeats >= 1

    run(body())


@pytest.mark.parametrize("url", SIM)
def test_actuator_fault_latched_until_reset(url):
    async def body():
        async with backend(url) as b:
            await b.enable()
            s0 = await b.read_sample()
            b.emulator.inject("actuator_fault", 5, FaultCode.DRIVER)
            with pytest.raises(DeviceFaultError, match="actuator 5"):
                for _ in range(200):
                    s0 = await b.read_sample()
            start = b.emulator.model.injection_log[-1][0]
            assert (start - s0.seq) % 65536 <= 1  # reported before the first affected sample
            assert b.state is LifecycleState.FAULT
            model = b.emulator.model
            assert model.state is DeviceState.FAULT
            with pytest.raises(DeviceFaultError):
                await b.enable()
            # The board itself ignores setpoints while faulted (bypassing the host checks).
            from continuum_wrench.actuation.messages import ActuatorSetpoints

            before = model.counters.ignored_setpoints
            await b._send(ActuatorSetpoints((100,) * 9))
            for _ in range(20):
                await b.read_sample()
            assert model.counters.ignored_setpoints == before + 1
            assert np.all(model.motor_m == 0.0)
            await b.reset_fault()
            await b.enable()
            assert b.state is LifecycleState.ENABLED

    run(body())


@pytest.mark.realtime
def test_serial_disconnect_never_hangs_a_read():
    async def body():
        async with backend("sim+serial://") as b:
            await b.read_sample()
            b.emulator.disconnect()
            with pytest.raises(DisconnectedError):
                for _ in range(1000):
                    await b.read_sample()
            with pytest.raises(DisconnectedError):
                await b.read_sample()
            assert b.state is LifecycleState.FAULT

    run(body(), timeout_s=20)


@pytest.mark.realtime
def test_can_disconnect_never_hangs_a_read():
    """The board in this process (``plant_factory``: ``?process=0``) on a python-can
    ``virtual`` bus, which cannot tell a close: the silence is caught as a timeout."""

    async def body():
        async with backend("sim://") as b:
            assert b.board is None
            await b.read_sample()
            b.emulator.disconnect()
            with pytest.raises(HeartbeatTimeoutError):
                for _ in range(1000):
                    await b.read_sample()
            with pytest.raises(HeartbeatTimeoutError):
                await b.read_sample(timeout_s=0.05)

    run(body(), timeout_s=20)


@pytest.mark.realtime
def test_can_disconnect_with_the_board_in_its_own_process_is_a_disconnect():
    """The default sim:// (board in its own process, a socket pair): the close itself is
    seen, DisconnectedError after the samples the board sent and on every read from then
    on, never a heartbeat timeout."""
    import importlib.util

    if importlib.util.find_spec("continuum_wrench.sim_backend.plant") is None:
        pytest.skip("the robot plant is not installed")

    async def body():
        async with open_backend("sim://") as b:
            assert b.board is not None
            await b.read_sample()
            b.simulator.disconnect()
            with pytest.raises(DisconnectedError):
                for _ in range(1000):
                    await b.read_sample()
            with pytest.raises(DisconnectedError):
                await b.read_sample()
            assert b.state is LifecycleState.FAULT and b.stats.heartbeat_timeouts == 0

    run(body(), timeout_s=20)


@pytest.mark.parametrize("url", SIM)
def test_corrupted_frames_never_become_wrong_samples(url):
    async def body():
        faults = FaultPlan(corrupt_byte_rate=2e-3, seed=3)
        async with backend(url, faults=faults, record_samples=True) as b:
            got, faults_seen = [], 0
            while len(got) < 1500:
                try:
                    got.append(await b.read_sample())
                except DeviceFaultError:  # a corrupted command may be a (rare) fault
                    faults_seen += 1
                    assert faults_seen < 1000, f"{faults_seen} faults for {len(got)} samples read"

            sent = b.emulator.sent_samples
            for s in got:
                assert s.seq in sent, "a sample the board never sent intact"
                assert tuple(s.counts.tolist()) == sent[s.seq]
            assert b.emulator.stats.corrupted > 0
            assert b.stats.gaps > 0
            if url == "sim+serial://":
                assert b.stats.frame_errors > 0

    run(body())


def test_faults_from_scenario_file(tmp_path):
    p = tmp_path / "scenario.toml"
    p.write_text(
        "[device]\ngain_error_std = 0.0\noffset_error_std_counts = 0.0\n"
        "[faults]\nsaturated_channels = [7]\nsaturated_at_s = 0.1\n"
    )

    async def body():
        async with open_backend(f"sim://?scenario={p}", plant_factory=SpringPlant) as b:
            s, _ = await read_until(b, lambda s: s.saturated[7], 2000)
            assert s.counts[7] == 4095

    run(body())
    p.write_text("[faults]\nstuck_chanels = [1]\n")
    with pytest.raises(UnknownKeyError, match="stuck_chanels"):
        open_backend(f"sim://?scenario={p}", plant_factory=SpringPlant)


def test_unknown_scheme_and_missing_hardware():
    with pytest.raises(BackendUnavailableError, match="unknown backend scheme"):
        open_backend("tcp://robot")

    async def body():
        cfg = BackendConfig(connect_timeout_s=0.2)
        b = open_backend("can://virtual/nobody-here", config=cfg)
        with pytest.raises(BackendUnavailableError, match="no device heartbeat"):
            await b.open()
        assert b.state is LifecycleState.CLOSED
        with pytest.raises(BackendUnavailableError, match="cannot open the port"):
            await open_backend("serial:///dev/does-not-exist").open()

    run(body())


def test_link_budget_refused_at_open():
    from continuum_wrench.errors import LinkBudgetError

    async def body():
        b = open_backend("sim+serial://?baud=115200", plant_factory=SpringPlant)
        with pytest.raises(LinkBudgetError, match="%"):
            await b.open()

    run(body())


def test_missing_robot_plant_is_named():
    import importlib.util

    if importlib.util.find_spec("continuum_wrench.sim_backend.plant") is not None:
        pytest.skip("the robot plant is installed")
    with pytest.raises(BackendUnavailableError, match="plant is not installed"):
        run(open_backend("sim://").open())
