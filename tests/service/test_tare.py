"""``run --tare``: the load cells tared in the commanded pose (the wrench reads zero there),
recorded as an event with its values and on /loadcell/tare, and replayed bit-exact."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import numpy as np
import pytest

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.cli import main
from continuum_wrench.daq.service import AcquisitionService
from continuum_wrench.errors import InputError, SafetyError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.logging import open_recording

G = 9.80665e-3  # N per gram-force


def _tared_run(
    path, capsys, move: bool = True
) -> tuple[int, Any, list[str], np.ndarray, list[int]]:
    """``run --tare`` after a move on the virtual clock: the tare's stamp and record, the
    TARE events, (stamp, force in g) of every estimate and their stamps as integers."""
    rec, stats = path / "tare.mcap", path / "stats.json"
    argv = ["run", "--backend", "sim://?clock=virtual", "--duration", "3", "--tare"]
    if move:
        argv += ["--psi-deg", "30,0,20,90,10,180", "--move-duration", "1"]
    assert main([*argv, "--record", str(rec), "--stats-json", str(stats)]) == 0
    summary = json.loads(stats.read_text())
    assert summary["tare_error"] is None and summary["failure"] is None
    tares, events, force, stamps = [], [], [], []
    with open_recording(rec) as r:
        for topic, stamp, record in r.iter(
            topics=["/loadcell/tare", "/events", "/wrench/estimate"]
        ):
            if topic == "/loadcell/tare":
                tares.append((stamp, record))
            elif topic == "/events" and record.code == "TARE":
                events.append(record.text)
            elif topic == "/wrench/estimate":
                force.append((stamp, *(np.asarray(record.force_n) / G)))
                stamps.append(stamp)
    assert len(tares) == len(events) == 1
    capsys.readouterr()
    return tares[0][0], tares[0][1], events, np.array(force), stamps


def test_a_tare_in_the_commanded_pose_zeroes_the_wrench_and_replays_bit_exact(
    tmp_path, capsys
) -> None:
    stamp, tare, events, f, _ = _tared_run(tmp_path, capsys)
    assert len(tare.mean_counts) == len(tare.expected_n) == len(tare.tare_n) == 9
    assert np.any(np.abs(tare.expected_n) > 0.05)  # a bent pose holds forces of its own
    assert "in the pose" in events[0] and "mean counts" in events[0]
    # the mean force vector (per-sample noise is a gram or so at 12 bits and 100 counts/N)
    before = np.linalg.norm(f[f[:, 0] < stamp][-100:, 1:].mean(axis=0))
    after = np.linalg.norm(f[f[:, 0] > stamp][:500, 1:].mean(axis=0))
    # the simulated robot differs from the model in this pose; tared there, it reads ~0
    # (what is left is the noise of the tare's 200-sample mean)
    assert after < 1.0 and after < before / 20, (before, after)
    assert main(["replay", str(tmp_path / "tare.mcap"), "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == out["bit_exact"] == out["compared"] == len(f)


@pytest.mark.parametrize("move", [True, False], ids=["after a move", "at the start"])
def test_a_tare_on_the_virtual_clock_repeats_sample_for_sample(tmp_path, capsys, move) -> None:
    """The settle counts from the board's tick of the disable (or of the DISABLED it
    reported when the link opened) and the samples queued unread are converted with the
    new tare: how far the host's receive side runs ahead of the loop (the machine's load)
    changes neither the tare's window nor the forces after it."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = _tared_run(tmp_path / "a", capsys, move)
    second = _tared_run(tmp_path / "b", capsys, move)
    # the tare's stamp from the first estimate's, in ns (integers: a float64 of an epoch
    # stamp in ns is 256 ns coarse)
    assert first[0] - first[4][0] == second[0] - second[4][0]
    assert first[1].mean_counts == second[1].mean_counts
    assert first[1].tare_n == second[1].tare_n
    a, b = first[3], second[3]
    assert len(a) == len(b)
    np.testing.assert_array_equal(a[:, 1:], b[:, 1:])  # every estimate, bit for bit


def test_a_tare_that_cannot_run_fails_the_run_with_one_line(tmp_path, capsys) -> None:
    # the run ends (0.1 s) before the 200 samples of the tare are taken
    argv = ["run", "--backend", "sim://?clock=virtual", "--duration", "0.1", "--tare"]
    assert main(argv) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("continuum-wrench run: error: --tare failed:")


class _Seqs:
    """Sink: the sequence numbers of the samples the loop has published."""

    def __init__(self) -> None:
        self.seqs: list[int] = []

    def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        if topic == "/loadcell/raw":
            self.seqs.append(int(record.seq))

    def close(self) -> None:
        """Nothing to release (the Sink protocol's end of a run)."""


def test_disable_motion_settles_from_the_boards_report_and_refuses_what_it_cannot() -> None:
    """``disable_motion(settle_samples=N)`` on the virtual clock returns after the loop has
    processed the sample N ticks after the board's DISABLED report, before the next one;
    a negative N and a loop that does not run are refused."""

    async def go() -> tuple[int, int, list[int]]:
        async with open_backend("sim://?process=0&clock=virtual") as b:
            seqs = _Seqs()
            svc = AcquisitionService(b, RobotModel.reference(), [seqs])
            with pytest.raises(InputError, match="settle_samples"):
                await svc.disable_motion(settle_samples=-1)
            with pytest.raises(SafetyError, match="not running"):
                await svc.disable_motion(settle_samples=10)
            await b.enable()
            loop = asyncio.create_task(svc.run(None))
            try:
                await asyncio.sleep(0)  # the loop's first step: it runs
                await svc.after_samples(50)
                await svc.disable_motion(settle_samples=120)
                tick, last = b.device_state_tick, seqs.seqs[-1]
                await svc.disable_motion(settle_samples=30)  # already disabled: from now
                after = list(seqs.seqs)
            finally:
                svc.stop()
                await loop
        assert tick is not None
        return tick, last, after

    tick, last, after = asyncio.run(go())
    # a new host's tick 0 is sequence 0 (the board restarts its count for it)
    assert last == tick + 120
    assert after[-1] - last >= 30
