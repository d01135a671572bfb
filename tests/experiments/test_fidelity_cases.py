"""``study fidelity``'s cases (issue 15 item 4): every truth x every estimator.

The JSON contract end to end (``--quick``), the bootstrap intervals, an analytic check of
the grid (the paper's estimator with the arc truth's own kinematics is exact on it) and the
device-path bench (a calibrated paper estimator on the arc truth reads the weights to the
board's noise and counts).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from continuum_wrench.cli import main
from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.experiments.fidelity import (
    ESTIMATORS,
    TRUTHS,
    CaseOptions,
    bootstrap_ci,
    calibrate_bench,
    device_bench,
    error_stats,
    grid_errors,
    quick_plan,
    run_truth_grid,
    truth_plant,
)

BENCH_KEYS = {"truth", "estimator", "friction_gf", "force_std_g", "moment_std_mNm"}
GRID_KEYS = {"truth", "estimator", "force_p95_g", "moment_p95_mNm", "n"}
TRUTH_NAMES = {"arc", "cosserat_hole_fit_0", "cosserat_hole_fit_1", "rods"}


def _check_ci(stats: dict) -> None:
    for name in ("mean", "std", "p95", "max"):
        lo, hi = stats["ci"][name]
        v = stats[name]
        assert math.isfinite(v) and math.isfinite(lo) and math.isfinite(hi), name
        assert lo <= v <= hi, (name, lo, v, hi)


@pytest.mark.slow
def test_quick_study_keeps_the_json_contract(tmp_path, capsys):
    out = tmp_path / "fid"
    # the truths in two processes (the parallel path, and half the wall time of one)
    rc = main(["study", "fidelity", "--quick", "--no-first-order", "--out", str(out), "--json",
               "--quiet", "--jobs", "2"])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(TRUTHS) == TRUTH_NAMES and set(ESTIMATORS) == {"paper", "twist"}
    bench, grid = summary["bench"], summary["grid"]
    # one bench row per truth x estimator x friction, one grid row per truth x estimator
    assert len(bench) == 4 * 2 * 2 and len(grid) == 4 * 2
    assert {(r["truth"], r["estimator"], r["friction_gf"]) for r in bench} == {
        (t, e, f) for t in TRUTH_NAMES for e in ("paper", "twist") for f in (0.3, 10.0)
    }
    assert {(r["truth"], r["estimator"]) for r in grid} == {
        (t, e) for t in TRUTH_NAMES for e in ("paper", "twist")
    }
    for r in bench:
        assert BENCH_KEYS <= set(r)
        for k in ("friction_gf", "force_std_g", "moment_std_mNm"):
            assert isinstance(r[k], float) and math.isfinite(r[k]) and r[k] >= 0, (k, r[k])
        assert r["held_out"] == ["C3"] and r["fitted"] == ["C1", "C2", "C1s", "C2s"]
        # the contract's std is the calibrate summary's: the same as the errors' own
        assert r["force_g"]["std"] == pytest.approx(r["force_std_g"], rel=1e-9)
        assert r["moment_mNm"]["std"] == pytest.approx(r["moment_std_mNm"], rel=1e-9)
        _check_ci(r["force_g"])
        _check_ci(r["moment_mNm"])
    for r in grid:
        assert GRID_KEYS <= set(r)
        assert isinstance(r["n"], int) and r["n"] > 0
        assert 0.0 <= r["well_conditioned"]["fraction"] <= 1.0
        assert (r["twist_valid"] is None) == (r["estimator"] == "paper")
        for k in ("force_p95_g", "moment_p95_mNm"):
            assert isinstance(r[k], float) and math.isfinite(r[k]) and r[k] >= 0, (k, r[k])
        _check_ci(r["force_g"])
        _check_ci(r["moment_mNm"])
    assert summary["first_order"] is None
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["bench"] == bench and on_disk["grid"] == grid
    for name in ("cases_bench.csv", "cases_grid.csv", "cases_bench.png",
                 "cases_grid_histograms.png", "report.md"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "0.94" in report and "1.70" in report  # the paper's rig beside the cases
    for t in TRUTH_NAMES:
        for e in ("paper", "twist"):
            assert f"**{t}, {e}.**" in report  # a paragraph per case


def test_bootstrap_interval_of_a_mean_has_the_textbook_width():
    rng = np.random.default_rng(3)
    x = rng.normal(2.0, 1.0, size=(400, 1))
    lo, hi = bootstrap_ci(x, lambda a: float(np.mean(a)), 2000, np.random.default_rng(1))
    assert lo < 2.0 < hi
    assert hi - lo == pytest.approx(2 * 1.96 / math.sqrt(400), rel=0.15)
    stats = error_stats(rng.normal(size=(50, 3)), 500)
    _check_ci(stats)
    assert stats["n"] == 50 and stats["ci"]["std"][0] < 1.0 < stats["ci"]["std"][1]


def test_paper_estimator_on_the_arc_truth_without_noise_is_exact():
    """The arc truth is eq. (13) of the Table II robot with its corrections, gravity and
    preload; its own forces (no board, no friction), tared, give the applied wrench back
    through eq. (17) with the truth's kinematics (gravity and the common-mode preload
    cancel in the tare at fixed q). With ideal kinematics the same loads err by grams."""
    o = CaseOptions(truths=("arc",), n_configs=3, loads_per_config=4)
    grid = run_truth_grid("arc", o)
    assert len(grid["rows"]) == 12 and not grid["failures"]
    truth = truth_plant("arc").robot
    own = replace(
        truth, segments=tuple(replace(s, mass_per_length_kg_m=0.0) for s in truth.segments)
    )
    exact = grid_errors(grid["rows"], own, None)["errors"]
    assert np.max(np.abs(exact)) < 1e-6  # g and mN m
    ideal = grid_errors(grid["rows"], RobotModel.reference(), None)["errors"]
    assert np.max(np.abs(ideal[:, :3])) > 0.5
    # the loads are what the grid says: |f| = m g, every second one horizontal
    for r in grid["rows"]:
        assert np.linalg.norm(r["applied"][:3]) == pytest.approx(r["mass_g"] * 9.80665e-3)
        if r["sideways"]:
            assert r["applied"][2] == pytest.approx(0.0, abs=1e-12)


def test_device_bench_reads_the_board_and_calibrates_the_paper_estimator():
    """The quick plan on the arc truth through the board: the counts are the board's (its
    gain errors: the raw tared forces err by about their 0.5 %), and the default calibrate
    fit of the paper estimator reads the held-out C3 to the noise and the counts."""
    data = device_bench("arc", 0.3, quick_plan())
    assert [s.config for s in data.samples][::2] == ["C1", "C2", "C1s", "C2s", "C3"]
    counts = np.array([s.counts_load for s in data.samples])
    assert np.all((counts > 0) & (counts < 4095))
    assert np.any(counts != np.rint(counts))  # window means of noisy 12-bit samples
    cal = calibrate_bench(data, "paper")
    s = cal["summary"]
    assert s["held_out_configs"] == ["C3"]
    before, after = s["before"]["held_out"], s["after"]["held_out"]
    assert after["force"]["std_g"] < 0.5 < before["force"]["std_g"]
    assert np.std(cal["errors"][:, :3], ddof=1) == pytest.approx(after["force"]["std_g"])


def test_the_twist_estimators_elements_per_segment_reach_its_grid_and_are_checked(tmp_path, capsys):
    """``--twist-pieces``: the uncalibrated grid estimator starts from a stiffness for that
    many elements per segment (and runs them); a count outside 1..8 is refused by name."""
    from continuum_wrench.experiments.fidelity import grid_estimators

    for pieces in (1, 3):
        _, stiffness = grid_estimators(None, pieces)["twist"]
        assert stiffness.pieces == pieces
    assert grid_estimators(None)["paper"][1] is None
    for bad in (0, 9, True, 2.0):
        with pytest.raises(InputError, match="twist_pieces"):
            CaseOptions(twist_pieces=bad)
    with pytest.raises(SystemExit) as usage:  # argparse's usage error, before any work
        main(["study", "fidelity", "--out", str(tmp_path / "s"), "--twist-pieces", "9"])
    assert usage.value.code == 2
    assert "--twist-pieces: '9' must be a whole number in [1, 8]" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
