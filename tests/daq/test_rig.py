"""The rig (``daq.rig``): the one composition root. Everything is loaded and checked before
anything opens; a mismatched calibration closes what it opened; what only a simulator can
do is reached through the ``Simulated`` protocol."""

from __future__ import annotations

import asyncio
import os
from dataclasses import replace

import pytest
from mcap.reader import make_reader

from continuum_wrench.actuation.backend import Simulated, SimulatorControl, simulator_of
from continuum_wrench.actuation.can_backend import CanBackend
from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.registry import SCHEMES, is_simulated, register_scheme
from continuum_wrench.actuation.units import Calibration, CalibrationIdentity
from continuum_wrench.daq.rig import Rig, RigOptions
from continuum_wrench.errors import (
    BadValueError,
    CalibrationMismatchError,
    InputError,
    SafetyError,
    UnknownKeyError,
)
from continuum_wrench.estimation import RobotModel
from tests.waiting import wait_until


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"backend_url": "sim://?colour=red"}, UnknownKeyError, "colour"),
        ({"backend_url": "sim:/"}, BadValueError, "sim://"),
        ({"backend_url": "sim://?clock=fast"}, BadValueError, "clock"),
        (
            {"scenario": {"device": {"sample_rate": 5}}},
            UnknownKeyError,
            "sample_rate",
        ),
        (
            {"backend_url": "can://virtual/rig-test", "scenario": "demo"},
            InputError,
            "simulated backend",
        ),
    ],
)
def test_bad_urls_and_scenarios_fail_before_anything_opens(options, error, match):
    with pytest.raises(error, match=match):
        Rig(RigOptions(**options))  # raised by the constructor: no backend exists to open


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_goal_on_a_real_rig_needs_enable_motion():
    rig = Rig(RigOptions(backend_url="can://virtual/rig-goal"))
    assert not rig.simulated and rig.simulator is None
    with pytest.raises(SafetyError, match="--enable-motion"):
        rig.check_goal([30, 0, 30, 0, 30, 0])
    moving = Rig(RigOptions(backend_url="can://virtual/rig-goal", enable_motion=True))
    assert moving.check_goal([30, 0, 30, 0, 30, 0]).shape == (6,)


def test_the_simulated_protocol_is_what_tells_a_simulator():
    sim = Rig(RigOptions(backend_url="sim://")).backend
    assert isinstance(sim, Simulated) and isinstance(simulator_of(sim), SimulatorControl)
    hw = CanBackend("virtual", "rig-proto")
    assert not isinstance(hw, Simulated) and simulator_of(hw) is None


def test_a_scheme_registered_as_simulated_is_one():
    assert is_simulated("sim://") and is_simulated("sim+serial://?segments=2")
    assert not is_simulated("can://virtual/x") and not is_simulated("serial:///dev/ttyX")
    register_scheme("mysim", SCHEMES["sim"], simulated=True)
    try:
        assert is_simulated("mysim://")
    finally:
        register_scheme("mysim", SCHEMES["sim"])
        del SCHEMES["mysim"]
    assert not is_simulated("mysim://")


def test_the_recording_carries_what_the_rig_is_made_of(tmp_path):
    """Robot, calibration in use (the board's range), scenario text, clock and board."""
    out = tmp_path / "r.mcap"

    async def main() -> dict:
        rig = Rig(RigOptions(backend_url="sim://?clock=virtual", scenario="demo"))
        assert rig.scenario_name == "demo" and rig.scenario is not None
        backend = await rig.open()
        try:
            assert backend.device_info is not None
            rec = rig.recorder(out, {"experiment": "rig-test"})
            for _ in range(20):
                await backend.read_sample()
            assert rig.simulator is not None and rig.simulator.truth() is not None
            rec.close()
            return rig.run_params()
        finally:
            assert await rig.close() == "ok"
            assert backend.state is LifecycleState.CLOSED

    params = asyncio.run(main())
    assert params["clock"] == "virtual" and params["scenario"] == "demo"
    assert params["device_info"]["counts_per_n"] == pytest.approx(100.0)
    with open(out, "rb") as f:
        reader = make_reader(f)
        names = {a.name for a in reader.iter_attachments()}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert "scenario.toml" in names
    flat = {k: v for m in meta.values() for k, v in m.items()}
    assert any("virtual" in v for v in flat.values())
    assert any("rig-test" in v for v in flat.values())


def test_a_calibration_for_another_board_is_refused_and_the_link_closed(tmp_path):
    ident = CalibrationIdentity(RobotModel.reference().digest(), "2026-12-17T00:00:00Z", 7, 200.0)
    path = tmp_path / "other.toml"
    replace(Calibration.default(), identity=ident).save(path)
    pids: list[int] = []

    async def main() -> Rig:
        rig = Rig(RigOptions(backend_url="sim://?clock=virtual", calibration_path=path))
        real_open = rig.backend.open

        async def open_and_note() -> None:
            await real_open()
            pids.append(rig.backend.board.pid)

        rig.backend.open = open_and_note  # type: ignore[method-assign]
        with pytest.raises(CalibrationMismatchError, match="--force"):
            await rig.open()
        return rig

    rig = asyncio.run(main())
    assert rig.backend.state is LifecycleState.CLOSED and rig.backend.board is None
    assert pids and pids[0] is not None
    wait_until(  # the board's process was stopped with the link
        lambda: not _alive(pids[0]), f"the board's process {pids[0]} to exit with the link"
    )

    async def forced() -> list[str]:
        rig = Rig(
            RigOptions(
                backend_url="sim://?clock=virtual", calibration_path=path, force_calibration=True
            )
        )
        await rig.open()
        try:
            return rig.warnings
        finally:
            await rig.close()

    warnings = asyncio.run(forced())
    assert warnings and any("200" in w for w in warnings)


@pytest.mark.slow
def test_the_readme_rig_example_runs_as_written():
    """README.md's library example of the rig, run in a fresh interpreter."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", readme, re.S) if "Rig(" in b]
    assert len(blocks) == 1, "README.md has one python example of the rig"
    done = subprocess.run(
        [sys.executable, "-c", blocks[0]], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    samples, _, info = done.stdout.strip().partition(" ")
    assert 495 <= int(samples) <= 505 and "counts_per_n" in info
