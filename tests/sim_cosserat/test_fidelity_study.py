"""``continuum-wrench study fidelity``: outputs, statistics and argument errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from continuum_wrench.cli import main
from continuum_wrench.errors import InputError
from continuum_wrench.experiments.fidelity import FidelityOptions, run_grid, write_study
from continuum_wrench.progress import Progress
from tests.progress_lines import assert_progress, progress_lines


@pytest.mark.slow
def test_quick_first_order_study_writes_every_output(tmp_path, capsys):
    """The first-order part alone (``write_study`` without cases: its summary as ever)."""
    out = tmp_path / "fid"
    with Progress("study", unit="configurations") as bar:
        summary = write_study(FidelityOptions.quick(n_configs=3, loads_per_config=2), out, bar)
    captured = capsys.readouterr()
    assert_progress(captured.err, "study")  # 3 grid + 3 bench + 3 calibration configurations
    assert progress_lines(captured.err, "study")[-1].startswith("study: 9/9 configurations")
    names = ["fidelity.csv", "bench.csv", "summary.json", "report.md"]
    names += ["map_force_error.png", "map_moment_error.png", "error_histograms.png"]
    for name in names:
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "fidelity.csv").open()))
    assert len(rows) == summary["grid"]["n_loads"] == 6
    bench = list(csv.DictReader((out / "bench.csv").open()))
    assert len(bench) == 12  # 3 configurations x 4 weights
    # the applied load is the weight: |f| = m g within rounding
    for r in bench:
        f = np.array([float(r[f"applied_{c}"]) for c in ("fx_g", "fy_g", "fz_g")])
        assert np.linalg.norm(f) == pytest.approx(float(r["load_g"]), rel=1e-6)
    report = (out / "report.md").read_text()
    assert "0.94" in report and "1.70" in report  # the paper's numbers side by side
    stats = summary["grid"]["ideal"]["tared_force_g"]
    assert stats["std"] > 0 and np.isfinite(stats["rms"])


def test_quiet_study_prints_no_progress(tmp_path, capsys):
    args = ["study", "fidelity", "--quick", "--configs", "2", "--loads-per-config", "1",
            "--no-bench", "--truths", "arc", "--out", str(tmp_path), "--json"]  # fmt: skip
    assert main([*args, "--quiet"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert captured.err == "" and summary["first_order"]["grid"]["n_loads"] == 2
    # no bench: the cases' grid only (the arc truth's 2 loads, both estimators)
    assert summary["bench"] == [] and [r["n"] for r in summary["grid"]] == [2, 2]
    assert main(args) == 0
    lines = progress_lines(capsys.readouterr().err, "study")  # 2 first-order + 2 arc grid
    assert lines[0].startswith("study: 1/4 configurations (25 %)") and "ETA " in lines[0]


def test_the_grid_measures_model_error_not_noise():
    """An inextensible, torsion-stiff truth without gravity is close to the arc model: the
    ideal estimator's errors shrink, so the study measures what the truth adds."""
    soft = run_grid(FidelityOptions.quick(n_configs=3, loads_per_config=2, gravity=False))
    stiff = run_grid(
        FidelityOptions.quick(
            n_configs=3,
            loads_per_config=2,
            gravity=False,
            axial_stiffness_scale=1e4,
            torsional_stiffness_scale=1e3,
        )
    )
    e_soft = soft["summary"]["ideal"]["tared_force_g"]["rms"]
    e_stiff = stiff["summary"]["ideal"]["tared_force_g"]["rms"]
    assert e_stiff < e_soft


def test_bad_arguments():
    with pytest.raises(InputError, match="n_configs"):
        FidelityOptions(n_configs=0)
    with pytest.raises(InputError, match="max_load_g"):
        FidelityOptions(max_load_g=-1.0)
    with pytest.raises(SystemExit) as exc:
        main(["study", "fidelity", "--configs", "0"])
    assert exc.value.code == 2
    for bad in (["--truths", "arc,cosserat"], ["--frictions-gf", "0.3,x"], ["--jobs", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(["study", "fidelity", *bad])
        assert exc.value.code == 2
