"""The service's per-cycle controller hook (daq.control) and the simulator handle."""

from __future__ import annotations

import asyncio

import numpy as np

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.service import AcquisitionService
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.estimation import RobotModel

G0 = 9.80665
LIGHT = {"device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002}}


class ListSink:
    def __init__(self) -> None:
        self.items: list[tuple[str, int, dict]] = []

    def publish(self, topic, stamp_ns, record) -> None:
        self.items.append((topic, stamp_ns, dict(record)))

    def close(self) -> None:
        pass


class Ramp:
    """Pushes backbone s1b1 by up to 50 um, 1 um per cycle; reports an event once."""

    def __init__(self) -> None:
        self.calls = 0
        self.seen_holding: list[bool] = []

    def step(self, inp: ControlInput) -> ControlOutput:
        self.calls += 1
        self.seen_holding.append(inp.holding)
        sp = np.zeros_like(inp.positions_m)
        sp[0] = min(self.calls, 50) * 1e-6
        events = [("info", "RAMP", "started")] if self.calls == 1 else []
        return ControlOutput(setpoints_m=sp, motion_active=True, events=events)


class Broken:
    def step(self, inp: ControlInput) -> ControlOutput:
        raise ZeroDivisionError("boom")


async def _run(controller, seconds: float, enable: bool = True):
    sink = ListSink()
    model = RobotModel.reference()
    async with open_backend("sim://", scenario=LIGHT) as backend:
        svc = AcquisitionService(
            backend, model, [sink], supervisor=Supervisor(SupervisorConfig(stale_after_s=2.0))
        )
        if enable:
            await backend.enable()
        svc.attach_controller(controller)
        task = asyncio.create_task(svc.run(seconds))
        stats = await task
        positions = np.array(backend.device.positions_m)
        return svc, stats, sink, positions


def test_controller_setpoints_are_written_and_its_events_published():
    ctl = Ramp()
    svc, stats, sink, positions = asyncio.run(_run(ctl, 1.0))
    assert ctl.calls == stats.samples > 100
    codes = [r["code"] for t, _s, r in sink.items if t == "/events"]
    assert codes.count("RAMP") == 1
    # the board followed the controller's setpoints (within one encoder count)
    assert abs(positions[0] - 50e-6) < 2e-6, positions
    assert np.allclose(positions[1:], 0.0, atol=2e-6)
    assert not svc.supervisor.holding


def test_setpoints_are_not_written_while_motion_is_disabled():
    ctl = Ramp()
    _svc, stats, _sink, positions = asyncio.run(_run(ctl, 0.5, enable=False))
    assert ctl.calls == stats.samples > 50
    assert np.allclose(positions, 0.0)


def test_a_failing_controller_latches_a_fault_and_holds():
    svc, stats, sink, positions = asyncio.run(_run(Broken(), 0.5))
    codes = [r["code"] for t, _s, r in sink.items if t == "/events"]
    assert "CONTROLLER_ERROR" in codes and stats.samples > 50
    assert svc.supervisor.holding and "CONTROLLER_ERROR" in svc.supervisor.reasons
    assert np.allclose(positions, 0.0)


def test_the_simulator_handle_hangs_a_weight_now():
    async def main():
        async with open_backend("sim://", scenario=LIGHT) as backend:
            for _ in range(20):
                await backend.read_sample()
            before = backend.simulator.truth()["wrench"].copy()
            backend.simulator.set_loads(
                [{"kind": "weight", "mass_g": 25.0, "direction": [1.0, 0.0, 0.0]}]
            )
            for _ in range(20):
                await backend.read_sample()
            after = backend.simulator.truth()["wrench"].copy()
            backend.simulator.set_loads([])
            for _ in range(20):
                await backend.read_sample()
            cleared = backend.simulator.truth()["wrench"].copy()
        return before, after, cleared

    before, after, cleared = asyncio.run(main())
    assert np.allclose(before, 0.0)
    assert np.allclose(after[:3], [25e-3 * G0, 0.0, 0.0])
    assert np.allclose(cleared, 0.0)


def test_bad_load_tables_are_rejected_by_name():
    import pytest

    from continuum_wrench.errors import UnknownKeyError

    async def main():
        async with open_backend("sim://", scenario=LIGHT) as backend:
            await backend.read_sample()
            with pytest.raises(UnknownKeyError, match="mass_kg"):
                backend.simulator.set_loads([{"kind": "weight", "mass_kg": 0.025}])

    asyncio.run(main())
