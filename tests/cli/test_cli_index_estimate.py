"""The index and estimate commands, run as a user runs them."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from continuum_wrench.cli import main
from continuum_wrench.estimation import RobotModel


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "continuum_wrench", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_index_at_json_matches_the_paper_figure():
    res = run_cli("index", "at", "--psi-deg", "60,-45,30,0,10,150", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["chi"] == pytest.approx(0.335, abs=5e-4)
    assert out["condition"] > 1
    assert {"force_norm", "moment_norm", "length_unit_m"} <= out.keys()


def test_index_at_text(capsys):
    assert main(["index", "at", "--psi-deg", "50,90,75,30,10,60"]) == 0
    text = capsys.readouterr().out
    assert "chi" in text and "0.3587" in text


def test_index_at_one_segment_mm_unit(tmp_path, capsys):
    cfg = tmp_path / "one.toml"
    cfg.write_text(
        "[robot]\npitch_radius_m = 3e-3\n[[segment]]\nlength_m = 0.05\n"
        "outer_diameter_m = 0.889e-3\ninner_diameter_m = 0.762e-3\nyoungs_modulus_pa = 62e9\n"
    )
    assert (
        main(
            [
                "index",
                "at",
                "--config",
                str(cfg),
                "--psi-deg",
                "45,10",
                "--length-unit",
                "1e-3",
                "--json",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["chi"] == pytest.approx(0.215, abs=5e-4)


def test_index_map_writes_csv_and_png(tmp_path, capsys):
    out = tmp_path / "map"
    assert (
        main(
            [
                "index",
                "map",
                "--out",
                str(out),
                "--x-range-deg",
                "1,89,9",
                "--y-range-deg",
                "-180,180,5",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    rows = list(csv.DictReader((out / "chi_map.csv").open()))
    assert len(rows) == 45 == summary["points"]
    assert set(rows[0]) == {"theta1_deg", "delta1_deg", "chi"}
    by_theta = {}
    for r in rows:
        by_theta.setdefault(r["theta1_deg"], set()).add(round(float(r["chi"]), 6))
    assert all(len(v) == 1 for v in by_theta.values())  # chi does not depend on delta_1
    png = (out / "chi_map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_index_design_chart(tmp_path, capsys):
    out = tmp_path / "design"
    assert (
        main(["index", "design", "--out", str(out), "--theta-range-deg", "0,90,91", "--json"]) == 0
    )
    summary = json.loads(capsys.readouterr().out)
    at45 = summary["chi_at_theta_45deg"]
    assert at45["5"] == pytest.approx(0.711, abs=1e-3)
    assert at45["50"] == pytest.approx(0.072, abs=1e-3)
    rows = list(csv.DictReader((out / "design_chart.csv").open()))
    assert len(rows) == 4 * 91
    assert (out / "design_chart.png").stat().st_size > 5000


def test_estimate_json_round_trip():
    model = RobotModel.reference()
    psi_deg = [60, -45, 30, 0, 10, 150]
    w = np.array([0.1, -0.2, 0.3, 0.004, -0.002, 0.001])
    tau = model.backbone_forces(np.radians(psi_deg), w)
    res = run_cli(
        "estimate",
        "--psi-deg",
        ",".join(map(str, psi_deg)),
        "--tau-n",
        ",".join(repr(float(t)) for t in tau),
        "--json",
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["valid"] is True
    np.testing.assert_allclose(out["wrench"], w, rtol=1e-9, atol=1e-12)
    assert out["force_g"][0] == pytest.approx(0.1 / 9.80665 * 1e3)


def test_estimate_straight_is_flagged_invalid(capsys):
    assert (
        main(["estimate", "--psi-deg", "90,0,90,0,90,0", "--tau-n", "0,0,0,0,0,0,0,0,0", "--json"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] is False
    assert all(np.isfinite(out["wrench"]))


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["estimate", "--psi-deg", "60,-45", "--tau-n", "1"], "needs 6 values"),
        (["estimate", "--psi-deg", "60,-45,30,0,10,150", "--tau-n", "1,2"], "needs 9 values"),
        (["estimate", "--psi-deg", "60,x,30,0,10,150", "--tau-n", "1"], "'x' is not a number"),
        (
            ["estimate", "--psi-deg", "60,-45,-50,0,10,150", "--tau-n", "0,0,0,0,0,0,0,0,0"],
            "bend limit",
        ),
        (
            ["index", "at", "--psi-deg", "60,-45,30,0,10,150", "--config", "/nonexistent.toml"],
            "not found",
        ),
        (["index", "at", "--psi-deg", "60,-45,30,0,10,150", "--length-unit", "-1"], "positive"),
        (["index", "map", "--x", "theta9"], "unknown configuration variable"),
    ],
)
def test_bad_arguments_are_one_line_errors(argv, words):
    res = run_cli(*argv)
    assert res.returncode == 2
    assert words in res.stderr
    assert "Traceback" not in res.stderr


def test_list_starting_with_a_minus_sign(tmp_path, capsys):
    cfg = tmp_path / "one.toml"
    cfg.write_text(
        "[robot]\npitch_radius_m = 3e-3\n[[segment]]\nlength_m = 0.05\nbend_limit_deg = 120\n"
        "outer_diameter_m = 0.889e-3\ninner_diameter_m = 0.762e-3\nyoungs_modulus_pa = 62e9\n"
    )
    assert main(["index", "at", "--config", str(cfg), "--psi-deg", "-10,45", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["psi_deg"] == [-10.0, 45.0]


def test_version_and_help():
    res = run_cli("--help")
    assert res.returncode == 0 and "index" in res.stdout and "estimate" in res.stdout
