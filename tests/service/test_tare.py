"""``run --tare``: the load cells tared in the commanded pose (the wrench reads zero there),
recorded as an event with its values and on /loadcell/tare, and replayed bit-exact."""

from __future__ import annotations

import json

import numpy as np

from continuum_wrench.cli import main
from continuum_wrench.logging import open_recording

G = 9.80665e-3  # N per gram-force


def test_a_tare_in_the_commanded_pose_zeroes_the_wrench_and_replays_bit_exact(
    tmp_path, capsys
) -> None:
    rec, stats = tmp_path / "tare.mcap", tmp_path / "stats.json"
    argv = ["run", "--backend", "sim://?clock=virtual", "--psi-deg", "30,0,20,90,10,180"]
    argv += ["--move-duration", "1", "--duration", "3", "--tare", "--record", str(rec)]
    assert main([*argv, "--stats-json", str(stats)]) == 0
    summary = json.loads(stats.read_text())
    assert summary["tare_error"] is None and summary["failure"] is None
    tares, events, force = [], [], []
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
    assert len(tares) == len(events) == 1
    stamp, tare = tares[0]
    assert len(tare.mean_counts) == len(tare.expected_n) == len(tare.tare_n) == 9
    assert np.any(np.abs(tare.expected_n) > 0.05)  # a bent pose holds forces of its own
    assert "in the pose" in events[0] and "mean counts" in events[0]
    f = np.array(force)
    # the mean force vector (per-sample noise is a gram or so at 12 bits and 100 counts/N)
    before = np.linalg.norm(f[f[:, 0] < stamp][-100:, 1:].mean(axis=0))
    after = np.linalg.norm(f[f[:, 0] > stamp][:500, 1:].mean(axis=0))
    # the simulated robot differs from the model in this pose; tared there, it reads ~0.
    # Not to the gram: when the tare's window starts after the move depends on the event
    # loop's turns even on the virtual clock (1710-1719 samples in; 0.14-1.08 g after, the
    # last in CI on 2026-12-18, the tree before that day's change alike): a known defect
    assert after < 1.5 and after < before / 20, (before, after)
    capsys.readouterr()
    assert main(["replay", str(rec), "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == out["bit_exact"] == out["compared"] == len(force)


def test_a_tare_that_cannot_run_fails_the_run_with_one_line(tmp_path, capsys) -> None:
    # the run ends (0.1 s) before the 200 samples of the tare are taken
    argv = ["run", "--backend", "sim://?clock=virtual", "--duration", "0.1", "--tare"]
    assert main(argv) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("continuum-wrench run: error: --tare failed:")
