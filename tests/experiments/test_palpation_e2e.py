"""End to end on the simulated rig: palpate a gland with a nodule (small plan to keep CI
short)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from continuum_wrench.cli import main
from tests.experiments.test_experiments_e2e import TRUE_CAL, URL

SCAN = """
[palpation]
points_m = [[-0.010, -0.008], [0.005, -0.0055], [0.0, -0.008]]
settle_s = 0.1
window_s = 0.1
move_duration_s = 0.5
[tissue]
center_m = [0.0415, -0.0518, 0.1332]
axis = [0.1152, 0.4924, -0.8627]
x_axis = [0.0, 1.0, 0.0]
stiffness_n_m = 150.0
nodule_center_m = [0.005, -0.0055]
nodule_radius_m = 0.003
nodule_stiffness_n_m = 400.0
"""


def test_palpate_finds_the_nodule(tmp_path, capsys):
    plan = tmp_path / "scan.toml"
    plan.write_text(SCAN)
    cal = tmp_path / "cal.toml"  # a calibrated robot: the truth's corrections (Table II)
    cal.write_text(TRUE_CAL)
    out = tmp_path / "palp"
    args = ["palpate", "--plan", str(plan), "--backend", URL, "--out", str(out), "--json"]
    args += ["--calibration", str(cal)]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["reachable"] == 3 and summary["measured"] >= 2
    with open(out / "stiffness_map.csv") as f:
        rows = list(csv.DictReader(f))
    k = np.array([float(r["stiffness_n_m"]) for r in rows])
    true_k = np.array([float(r["true_stiffness_n_m"]) for r in rows])
    assert int(np.nanargmax(k)) == 1  # the point over the nodule
    assert np.isfinite(k[1])
    finite = np.isfinite(k)
    assert np.all(k[finite] <= k[1])
    if np.isfinite(k[0]):  # plain tissue, far from the nodule
        assert k[0] == pytest.approx(true_k[0], rel=0.5)
    assert summary["over_nodule"] is True
    for name in ("stiffness_map.png", "chi_map.png", "palpation.mcap"):
        assert (out / name).stat().st_size > 0
