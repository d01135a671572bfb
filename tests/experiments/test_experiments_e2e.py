"""End to end on the simulated rig: bench run -> results, report, MCAP -> calibrate -> replay,
and palpate. Small plans (few loads and points) to keep CI short; the board runs in this
process (the sim:// default)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
from dataclasses import replace

import numpy as np
import pytest

from continuum_wrench.actuation.units import Calibration
from continuum_wrench.cli import EXIT_FAILED, main
from continuum_wrench.errors import CalibrationMismatchError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import compiled_available
from continuum_wrench.experiments.report import COLUMNS, read_results
from continuum_wrench.logging import open_recording
from tests.progress_lines import assert_progress, progress_lines

URL = "sim://"
PLAN = """
[bench]
loads_g = [20.0, 40.0]
move_duration_s = 2.0
settle_s = 0.2
load_settle_s = 0.1
window_s = 0.15
[[config]]
name = "K1"
psi_deg = [65.0, 0.0, 55.0, 90.0, 45.0, 30.0]
[[config]]
name = "C1"
psi_deg = [60.0, -45.0, 30.0, 0.0, 10.0, 150.0]
[[config]]
name = "C3"
psi_deg = [60.0, -150.0, 60.0, 45.0, 10.0, 60.0]
"""


#: the bench_dir run's stdout and stderr (not a terminal)
BENCH_OUTPUT: dict[str, str] = {}


@pytest.fixture(scope="module")
def bench_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    plan = out / "plan.toml"
    plan.write_text(PLAN)
    stdout, stderr = io.StringIO(), io.StringIO()
    args = ["bench", "run", "--plan", str(plan), "--backend", URL, "--out", str(out), "--json"]
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(args)
    BENCH_OUTPUT.update(out=stdout.getvalue(), err=stderr.getvalue())
    assert code == 0, BENCH_OUTPUT["err"]
    return out


@pytest.mark.slow
def test_bench_progress_goes_to_stderr_as_lines_with_an_eta(bench_dir):
    err = BENCH_OUTPUT["err"]
    assert_progress(err, "bench")
    assert progress_lines(err, "bench")[0].startswith("bench: 1/6 loads")
    assert json.loads(BENCH_OUTPUT["out"])["stats"]["n_rows"] == 6  # stdout: the JSON alone


@pytest.mark.slow
def test_bench_outputs(bench_dir):
    with open(bench_dir / "results.csv") as f:
        header = next(csv.reader(f))
    assert tuple(header) == COLUMNS
    rows = read_results(bench_dir / "results.csv")
    assert [(r.config, r.load_g) for r in rows] == [
        ("K1", 20),
        ("K1", 40),
        ("C1", 20),
        ("C1", 40),
        ("C3", 20),
        ("C3", 40),
    ]
    for r in rows:  # the simulator's truth: the weight pulls along -z
        assert r.applied[2] == pytest.approx(-r.load_g, abs=1e-6)
    # 20 g more pulls the sensed force down; at C1 ideal kinematics err by ~10 % only
    assert rows[1].sensed[2] < rows[0].sensed[2]
    assert -26.0 < rows[3].sensed[2] - rows[2].sensed[2] < -14.0
    for name in ("report.md", "sensed_vs_applied.png", "error_histogram.png", "steps.csv"):
        assert (bench_dir / name).stat().st_size > 0
    assert "Table III" in (bench_dir / "report.md").read_text()
    with open_recording(bench_dir / "bench.mcap") as rec:
        codes = [r["code"] for _, _, r in rec.iter(topics=("/events",))]
        assert "bench_plan.toml" in rec.attachments
    assert codes.count("BENCH_STEP") == 6 and "BENCH_DONE" in codes


@pytest.mark.slow
def test_calibrate_then_replay(bench_dir, tmp_path, capsys):
    cal = tmp_path / "cal.toml"
    args = ["calibrate", "--from", str(bench_dir), "--out", str(cal), "--holdout", "C1"]
    assert main([*args, "--fit", "kinematics", "--json", "--cv"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert_progress(captured.err, "calibrate")
    assert progress_lines(captured.err, "calibrate")[-1].startswith("calibrate: 3/3 fits")
    assert summary["held_out_configs"] == ["C1"]
    before = summary["before"]["held_out"]["force"]["rms_g"]
    after = summary["after"]["held_out"]["force"]["rms_g"]
    assert after < before
    parsed = Calibration.from_toml(cal)
    assert parsed.kinematics is not None and parsed.kinematics.correction_shape == "smooth"
    mcap = bench_dir / "bench.mcap"
    assert main(["replay", str(mcap), "--json"]) == 0
    captured = capsys.readouterr()
    rep = json.loads(captured.out)
    assert_progress(captured.err, "replay")
    assert rep["compared"] > 0 and rep["bit_exact"] == rep["compared"]
    out = tmp_path / "re.mcap"
    assert main(["replay", str(mcap), "--calibration", str(cal), "--out", str(out), "--json"]) == 0
    rep2 = json.loads(capsys.readouterr().out)
    assert rep2["samples"] == rep["samples"] and rep2["bit_exact"] < rep2["compared"]
    with open_recording(out) as rec:
        assert "[kinematics]" in rec.info.calibration_toml


@pytest.mark.slow
def test_quiet_prints_no_progress_and_the_same_json(bench_dir, tmp_path, capsys):
    cal = tmp_path / "cal.toml"
    args = ["calibrate", "--from", str(bench_dir), "--out", str(cal), "--json"]
    assert main([*args, "--quiet"]) == 0
    captured = capsys.readouterr()
    assert progress_lines(captured.err, "calibrate") == []
    quiet = json.loads(captured.out)
    assert main(args) == 0
    loud = json.loads(capsys.readouterr().out)
    assert quiet["parameters"] == loud["parameters"]
    assert main(["replay", str(bench_dir / "bench.mcap"), "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["compared"] > 0
    plan = tmp_path / "plan.toml"
    one_load = PLAN.replace("[20.0, 40.0]", "[20.0]")
    plan.write_text(one_load[: one_load.index('[[config]]\nname = "C1"')])  # K1, one load
    out = tmp_path / "b"
    bench = ["bench", "run", "--plan", str(plan), "--out", str(out), "--json", "--quiet"]
    assert main(bench) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["stats"]["n_rows"] == 1


@pytest.mark.slow
def test_default_calibration_generalises_and_knows_its_robot(bench_dir, tmp_path, capsys):
    """The default fit (kappa, theta_c, gain; regularised) on K1 and C1 makes the held-out C3
    better, within the target (force std <= 0.5 g, moment std <= 1.0 mN m), and the file
    names the robot it was fitted for."""
    cal = tmp_path / "cal.toml"
    assert main(["calibrate", "--from", str(bench_dir), "--out", str(cal), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["held_out_configs"] == ["C3"] and summary["warnings"] == []
    before, after = summary["before"]["held_out"], summary["after"]["held_out"]
    assert after["force"]["std_g"] <= 0.5 and after["moment"]["std_mNm"] <= 1.0, after
    assert after["force"]["std_g"] < before["force"]["std_g"]
    assert summary["at_bound"] == [] and summary["rank"] < summary["n_parameters"]
    names = summary["correlation"]["names"]
    assert len(summary["correlation"]["matrix"]) == len(names) == summary["n_parameters"]
    assert all(p["prior_std"] is not None for p in summary["parameters"].values())
    parsed = Calibration.from_toml(cal)
    assert parsed.identity is not None and parsed.fit is not None
    assert parsed.identity.robot_digest == RobotModel.reference().digest()
    assert parsed.fit.holdout == ("C3",)
    assert parsed.fit.held_out("C3").force_std_g == pytest.approx(after["force"]["std_g"])
    assert parsed.check_applies(RobotModel.reference().digest(), None, source=str(cal))
    other = replace(RobotModel.reference(), pitch_radius_m=3.3e-3).digest()
    with pytest.raises(CalibrationMismatchError, match="this robot is"):
        parsed.check_applies(other, None, source=str(cal))


@pytest.mark.slow
def test_a_twist_fit_for_two_elements_per_segment_is_written_and_run_with_them(
    bench_dir, tmp_path, capsys
):
    """A twist fit starts from the elements per segment asked for, the file's [twist] says
    how many the fit was for, and the estimator built from the file runs that many; the
    CLI's ``--twist-pieces`` without the twist estimator, or out of range, is refused."""
    from continuum_wrench.daq.pipeline import make_estimator
    from continuum_wrench.estimation.twist import TwistStiffness
    from continuum_wrench.experiments.calibration_io import (
        fitted_calibration,
        load_bench_data,
        run_calibration,
        twist_start,
    )

    data = load_bench_data(bench_dir)
    assert twist_start(data).pieces == 1 and twist_start(data, 2).pieces == 2
    # a real fit (one element: the compiled kernel; two take the reference kernel's
    # milliseconds an estimate, minutes for a fit), then its stiffness as one for two
    few = replace(data, samples=tuple(s for s in data.samples if s.config in ("K1", "C1")))
    fit, summary = run_calibration(few, ("gain",), estimator="twist")
    assert summary["twist"]["pieces"] == 1  # what calibrate --json prints
    st = fit.stiffness
    fit = replace(fit, stiffness=TwistStiffness(st.ei_nm2, st.gj_nm2, st.compliance_m_n, 2))
    cal = tmp_path / "cal.toml"
    fitted_calibration(data.calibration, fit, summary).save(cal, "test")
    parsed = Calibration.from_toml(cal)
    assert parsed.twist is not None and parsed.twist.pieces == 2
    assert parsed.twist.gj_nm2 == pytest.approx(st.gj_nm2)
    est = make_estimator(RobotModel.reference(), "twist", parsed)
    # the compiled kernel takes any count of elements where numba imports
    want = "compiled" if compiled_available() else "reference"
    assert est.twist.pieces == 2 and est.twist.kernel == want
    args = ["calibrate", "--from", str(bench_dir), "--out", str(tmp_path / "x.toml")]
    assert main([*args, "--twist-pieces", "2"]) == 2
    assert "twist_pieces is the twist estimator's" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:  # argparse's usage error
        main([*args, "--estimator", "twist", "--twist-pieces", "9"])
    err = capsys.readouterr().err
    assert usage.value.code == 2 and "--twist-pieces: '9' must be a whole number in [1, 8]" in err


@pytest.mark.slow
def test_strict_fails_an_unregularised_fit_and_writes_nothing(bench_dir, tmp_path, capsys):
    """Without a prior the gains alone absorb what the ideal kinematics get wrong on two
    configurations: gains on their bounds and a worse held-out C3; --strict exits 3."""
    cal = tmp_path / "cal.toml"
    args = ["calibrate", "--from", str(bench_dir), "--out", str(cal), "--json", "--strict"]
    assert main([*args, "--fit", "gain", "--prior-std", "gain=none"]) == EXIT_FAILED
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["warnings"] and summary["out"] is None and not cal.exists()
    assert "continuum-wrench calibrate: error:" in captured.err


TRUE_CAL = """
[kinematics]
kappa = [1.076, 1.075, 1.132]
theta_c_deg = [7.2, 7.3, 12.7]
correction_shape = "smooth"
[load_cells]
gain_n_per_count = 0.01
"""


RESEAT_PLAN = """
[bench]
loads_g = [15.0, 45.0]
move_duration_s = 2.0
settle_s = 0.2
load_settle_s = 0.1
window_s = 0.3
[[config]]
name = "C1"
psi_deg = [60.0, -45.0, 30.0, 0.0, 10.0, 150.0]
"""


@pytest.mark.slow
def test_reseated_windows_cancel_backbone_friction(tmp_path):
    """With the truth's corrections as calibration only friction, noise and the cells' gain
    errors are left; stiction (up to 0.45 gram-force per backbone, before and after) would
    be worth about a gram. Reseating before every window cancels it (bench.py _reseat)."""
    plan, cal, out = tmp_path / "plan.toml", tmp_path / "cal.toml", tmp_path / "b"
    plan.write_text(RESEAT_PLAN)
    cal.write_text(TRUE_CAL)
    args = ["bench", "run", "--plan", str(plan), "--backend", URL, "--out", str(out)]
    assert main([*args, "--calibration", str(cal)]) == 0
    rows = read_results(out / "results.csv")
    assert len(rows) == 2
    for r in rows:
        err = np.subtract(r.sensed, r.applied)
        assert np.abs(err[:3]).max() < 0.5, err  # grams
        assert np.abs(err[3:]).max() < 0.3, err  # mN m
