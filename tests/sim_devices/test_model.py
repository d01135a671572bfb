"""The simulated board without threads or I/O: actuators, load cells, watchdog."""

from __future__ import annotations

import numpy as np
from sim_devices_kit import SpringPlant

from continuum_wrench.actuation.messages import (
    ActuatorSetpoints,
    Command,
    DeviceCommand,
    DeviceFault,
    DeviceState,
    FaultCode,
    HostHeartbeat,
    LoadCellSample,
)
from continuum_wrench.sim_backend.devices.model import DeviceConfig, DeviceModel

MS = 1_000_000


def enabled_model(**cfg) -> tuple[DeviceModel, int]:
    m = DeviceModel(DeviceConfig(**cfg), SpringPlant())
    m.handle(HostHeartbeat(0), 0)
    m.handle(DeviceCommand(Command.ENABLE), 0)
    assert m.state is DeviceState.ENABLED
    return m, 0


def step(m: DeviceModel, t: int, n: int, heartbeat: bool = True) -> tuple[int, list]:
    out = []
    for _ in range(n):
        t += MS
        if heartbeat:
            m.handle(HostHeartbeat(0), t)
        out += m.tick(t)
    return t, out


def test_motion_respects_velocity_and_acceleration_limits():
    m, t = enabled_model(velocity_max_m_s=0.01, acceleration_max_m_s2=1.0)
    enc = m.encoder
    m.handle(ActuatorSetpoints(enc.to_counts(np.full(9, 5e-4))), t)
    xs, vs = [], []
    for _ in range(300):
        t, _ = step(m, t, 1)
        xs.append(m.motor_m[0])
        vs.append(m.velocity_m_s[0])
    v = np.diff(np.r_[0.0, xs]) / 1e-3
    assert np.max(np.abs(v)) <= 0.01 + 1e-12
    # |dv| <= a dt while moving; the final snap onto the target stops from at most 2 a dt
    assert np.max(np.abs(np.diff(np.r_[0.0, vs]))) <= 2 * 1.0 * 1e-3 * (1 + 1e-6)
    assert np.sort(np.abs(np.diff(np.r_[0.0, vs])))[-2] <= 1.0 * 1e-3 * (1 + 1e-6)
    assert abs(xs[-1] - 5e-4) < 1 / enc.counts_per_m
    assert m.state is DeviceState.ENABLED


def test_backlash_on_reversal():
    m, t = enabled_model(backlash_m=2e-5)
    enc = m.encoder
    m.handle(ActuatorSetpoints(enc.to_counts(np.full(9, 1e-4))), t)
    t, _ = step(m, t, 200)
    assert np.allclose(m.load_m, m.motor_m - 1e-5, atol=1e-9)  # dragged from behind
    m.handle(ActuatorSetpoints(enc.to_counts(np.full(9, 0.9e-4))), t)
    t, _ = step(m, t, 200)
    # reversed by 10 um: within the dead band, the load side has not moved
    assert np.allclose(m.load_m, m.encoder.to_m(m.encoder.to_counts(np.full(9, 1e-4))) - 1e-5)
    m.handle(ActuatorSetpoints(enc.to_counts(np.full(9, 0.5e-4))), t)
    t, _ = step(m, t, 200)
    assert np.allclose(m.load_m, m.motor_m + 1e-5, atol=1e-9)


def test_following_error_latches_and_needs_reset():
    m, t = enabled_model(velocity_max_m_s=0.001, following_error_max_m=1e-4)
    m.handle(ActuatorSetpoints(m.encoder.to_counts(np.full(9, 2e-3))), t)
    t, out = step(m, t, 5)
    assert m.state is DeviceState.FAULT and m.fault is FaultCode.FOLLOWING_ERROR
    assert any(isinstance(o, DeviceFault) for o in out)
    frozen = m.motor_m.copy()
    m.handle(DeviceCommand(Command.ENABLE), t)
    m.handle(ActuatorSetpoints(m.encoder.to_counts(np.zeros(9))), t)
    t, _ = step(m, t, 50)
    assert m.state is DeviceState.FAULT and np.array_equal(m.motor_m, frozen)
    m.handle(DeviceCommand(Command.FAULT_RESET), t)
    assert m.state is DeviceState.DISABLED and m.fault is FaultCode.NONE


def test_watchdog_trips_after_timeout_only_when_enabled():
    m, t = enabled_model(host_heartbeat_timeout_s=0.05)
    t, _ = step(m, t, 50, heartbeat=False)
    assert m.state is DeviceState.ENABLED  # 50 ms exactly: still alive
    t, out = step(m, t, 1, heartbeat=False)
    assert m.state is DeviceState.FAULT and m.fault is FaultCode.HOST_HEARTBEAT_LOST
    assert DeviceFault(FaultCode.HOST_HEARTBEAT_LOST, 255) in out
    d = DeviceModel(DeviceConfig(), SpringPlant())
    step(d, 0, 200, heartbeat=False)
    assert d.state is DeviceState.DISABLED
    d.handle(DeviceCommand(Command.ENABLE), 200 * MS)  # no host heartbeat: refused
    assert d.state is DeviceState.DISABLED


def test_quantisation_noise_and_saturation():
    plant = SpringPlant()
    m = DeviceModel(
        DeviceConfig(gain_error_std=0, offset_error_std_counts=0, drift_std_counts_per_s=0), plant
    )
    t, out = step(m, 0, 2000)
    counts = np.array([o.counts for o in out if isinstance(o, LoadCellSample)])
    assert m.config.counts_per_n == 100.0  # the one default of every command
    expected = 2048 + 100 * plant.preload_n
    assert np.all(np.abs(counts.mean(axis=0) - expected) < 0.15)
    std = counts.std(axis=0)
    # 0.5 gf = 0.49 counts, plus quantisation (1/12 count^2): 0.57 counts
    assert np.all((std > 0.48) & (std < 0.66))
    assert counts.dtype.kind == "i"
    plant.preload_n[0], plant.preload_n[1] = 50.0, -50.0
    _, out = step(m, t, 1)
    s = next(o for o in out if isinstance(o, LoadCellSample))
    assert s.counts[0] == 4095 and s.status[0] == 2
    assert s.counts[1] == 0 and s.status[1] == 1


def test_gain_offset_errors_and_drift_are_seeded():
    a = DeviceModel(DeviceConfig(seed=5), SpringPlant())
    b = DeviceModel(DeviceConfig(seed=5), SpringPlant())
    c = DeviceModel(DeviceConfig(seed=6), SpringPlant())
    assert np.array_equal(a.gain_counts_per_n, b.gain_counts_per_n)
    assert not np.array_equal(a.offset_counts, c.offset_counts)
    d = DeviceModel(DeviceConfig(drift_std_counts_per_s=1.0, noise_n=0.0), SpringPlant())
    e0 = d.expected_counts(np.zeros(9), 0.0)
    e1 = d.expected_counts(np.zeros(9), 10.0)
    np.testing.assert_allclose(e1 - e0, 10 * d.drift_counts_per_s)
