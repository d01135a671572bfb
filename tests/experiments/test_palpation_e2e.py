"""End to end on the simulated rig (its board in its own process): palpate a gland with a
nodule (small plans to keep CI short), on the suite's virtual clock and on real time.

The simulator's truth (``/sim/truth/wrench`` in the recording) checks what the controller
believed: on real time on a loaded machine the loop runs hundreds of milliseconds behind
the board, and the probe must still stop within the depth limit at every point and never
report a wrong stiffness (issue 13: 3.18 mm deep at 115 g, a NaN over the nodule)."""

from __future__ import annotations

import csv
import json
import tomllib

import numpy as np
import pytest

from continuum_wrench.cli import EXIT_FAILED, main
from continuum_wrench.experiments.palpation import parse_scan_plan
from continuum_wrench.logging import open_recording
from tests.experiments.test_experiments_e2e import TRUE_CAL, URL
from tests.progress_lines import assert_progress, progress_lines

TISSUE = """
[tissue]
center_m = [0.0415, -0.0518, 0.1332]
axis = [0.1152, 0.4924, -0.8627]
x_axis = [0.0, 1.0, 0.0]
stiffness_n_m = 150.0
nodule_center_m = [0.005, -0.0055]
nodule_radius_m = 0.003
nodule_stiffness_n_m = 400.0
"""
SCAN = (
    """
[palpation]
points_m = [[-0.010, -0.008], [0.005, -0.0055], [0.0, -0.008]]
standoff_m = 0.003
registration_tolerance_m = 0.0007
approach_speed_m_s = 0.005
press_speed_m_s = 0.002
path_speed_m_s = 0.02
settle_s = 0.05
window_s = 0.1
move_duration_s = 0.5
"""
    + TISSUE
)
#: a plain point and the nodule's, for the run on real time
RT_SCAN = SCAN.replace(
    "[[-0.010, -0.008], [0.005, -0.0055], [0.0, -0.008]]", "[[-0.010, -0.008], [0.005, -0.0055]]"
)
#: what stops a real-time scan on a machine too loaded for it: the loop 5 s behind, the
#: board starved for 0.5 s (lost samples) or for its watchdog, setpoints late by a stall
HOST_LOAD_HOLDS = (
    "LOOP_OVERRUN", "SAMPLE_GAP", "STALE_SAMPLES", "HOST_HEARTBEAT_LOST", "FOLLOWING_ERROR",
)  # fmt: skip
#: the nodule point alone, with a force limit below what 0.5 mm of it takes (~33 g)
FAULT_SCAN = (
    """
[palpation]
points_m = [[0.005, -0.0055]]
standoff_m = 0.002
force_limit_g = 12.0
settle_s = 0.1
window_s = 0.1
"""
    + TISSUE
)
OLD_COLUMNS = (
    "point", "x_mm", "y_mm", "px_m", "py_m", "pz_m", "nx", "ny", "nz", "reachable",
    "contact", "stiffness_n_m", "normal_force_g", "depth_mm", "chi",
    "true_stiffness_n_m", "note",
)  # fmt: skip


def _palpate(tmp_path, scan: str, calibrated: bool = True, extra=(), url: str = URL):
    plan = tmp_path / "scan.toml"
    plan.write_text(scan)
    out = tmp_path / "palp"
    args = ["palpate", "--plan", str(plan), "--backend", url, "--out", str(out), "--json"]
    if calibrated:
        cal = tmp_path / "cal.toml"  # a calibrated robot: the truth's corrections (Table II)
        cal.write_text(TRUE_CAL)
        args += ["--calibration", str(cal)]
    return main([*args, *extra]), out


def _contact_episodes(path) -> list[float]:
    """The largest true contact force (N) of each contact, in order (simulator truth)."""
    with open_recording(path) as rec:
        f = np.array(
            [np.linalg.norm(r["force_n"]) for _, _, r in rec.iter(topics=("/sim/truth/wrench",))]
        )
    on = np.concatenate([[False], f > 1e-9, [False]])
    edges = np.flatnonzero(np.diff(on.astype(int)))
    return [float(f[a:b].max()) for a, b in zip(edges[0::2], edges[1::2], strict=True)]


def _check_bounds_and_readings(out, summary, scan: str) -> tuple[list[dict], np.ndarray]:
    """What must hold at every point, whatever the lag: the tip within the depth limit of
    contact (what the loop saw, and the truth: the planned depth plus the indentation at
    the contact threshold), and every valid reading true (an invalid one is NaN)."""
    plan = parse_scan_plan(tomllib.loads(scan))
    with open(out / "stiffness_map.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0])[: len(OLD_COLUMNS)] == OLD_COLUMNS
    true_k = np.array([float(r["true_stiffness_n_m"]) for r in rows])
    touched = []
    for r, rec, kt in zip(rows, summary["results"], true_k, strict=True):
        assert rec["chi"] == pytest.approx(float(r["chi"]), abs=1e-4)
        if r["status"] == "measured":
            assert float(r["stiffness_n_m"]) == pytest.approx(kt, rel=0.15)
            assert 0.2 < float(r["chi"]) < 1.0 and 0.1 < float(r["force_bound_g"]) < 2.0
            assert float(r["depth_mm"]) == pytest.approx(0.5, abs=0.02)
        else:
            assert r["stiffness_n_m"] == "nan" and rec["stiffness_n_m"] is None
        if rec["contact"]:
            assert r["contact"] == "1"
            assert rec["max_depth_mm"] <= summary["depth_limit_mm"]  # what the loop saw
            touched.append(kt)
    peaks = _contact_episodes(out / "palpation.mcap")
    assert len(peaks) >= len(touched)  # the last may have been cut by a hold before contact
    for peak, kt in zip(peaks, touched, strict=False):
        assert peak / kt <= plan.depth_limit_m + plan.contact_force_n / kt
    return rows, true_k


@pytest.mark.slow
def test_palpate_finds_the_nodule(tmp_path, capsys):
    code, out = _palpate(tmp_path, SCAN)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "no --calibration" not in captured.err
    assert_progress(captured.err, "palpate")  # stderr is no terminal: lines with an ETA
    assert progress_lines(captured.err, "palpate")[0].startswith("palpate: 1/3 points")
    summary = json.loads(captured.out)
    assert summary["fault"] is None and summary["calibrated"] is True
    rows, _ = _check_bounds_and_readings(out, summary, SCAN)
    assert [r["status"] for r in rows] == ["measured"] * 3, [r["note"] for r in rows]
    k = np.array([float(r["stiffness_n_m"]) for r in rows])
    assert int(np.argmax(k)) == 1  # the point over the nodule
    assert summary["detection"]["claimed"] is True
    assert summary["over_nodule"] is True
    assert summary["coverage"]["measured_area_mm2"] > 0
    for name in ("stiffness_map.png", "chi_map.png", "palpation.mcap"):
        assert (out / name).stat().st_size > 0


@pytest.mark.realtime
def test_palpate_on_real_time_keeps_its_bounds(tmp_path, capsys):
    """The board on its own real-time clock, the loop as far behind it as the machine makes
    it (0.2-1 s measured on a loaded 2-core VM): the same bounds and readings. A machine so
    loaded that the service holds (HOST_LOAD_HOLDS) ends the scan with a fault naming that
    hold, never with a bad reading."""
    code, out = _palpate(tmp_path, RT_SCAN, url="sim://?clock=real")
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    if code != 0:  # only a hold for the host's load (the loop or the board starved)
        # the service's hold (MOTION_HELD), or a move the board aborted: a board starved of
        # its ticks lags the streamed setpoints into FOLLOWING_ERROR (PALPATE_FAILED, CI 19)
        assert code == EXIT_FAILED, captured.err
        assert summary["fault"]["code"] in ("MOTION_HELD", "PALPATE_FAILED"), captured.err
        assert any(h in summary["fault"]["text"] for h in HOST_LOAD_HOLDS), captured.err
        if summary["fault"]["code"] == "PALPATE_FAILED":
            assert "FOLLOWING_ERROR" in summary["fault"]["text"], captured.err
    rows, _ = _check_bounds_and_readings(out, summary, RT_SCAN)
    if code == 0:
        assert [r["status"] for r in rows] == ["measured"] * 2, [r["note"] for r in rows]
        assert float(rows[1]["stiffness_n_m"]) > 2.5 * float(rows[0]["stiffness_n_m"])


@pytest.mark.slow
def test_force_limit_is_a_fault_exit_3_with_everything_written(tmp_path, capsys):
    code, out = _palpate(tmp_path, FAULT_SCAN, extra=["--quiet"])
    captured = capsys.readouterr()
    assert code == EXIT_FAILED
    assert progress_lines(captured.err, "palpate") == []  # --quiet: the error line only
    line = captured.err.strip().splitlines()[-1]
    assert line.startswith("continuum-wrench palpate: error: point 0 at (5.0, -5.5) mm faulted")
    assert "PALPATE_FORCE_LIMIT" in line and "limit 0.700 mm" in line and "(limit 12 g)" in line
    assert "past contact" in line
    summary = json.loads(captured.out)
    assert summary["fault"]["point"] == 0 and summary["fault"]["code"] == "PALPATE_FORCE_LIMIT"
    (rec,) = summary["results"]
    assert rec["status"] == "faulted" and rec["stiffness_n_m"] is None
    assert rec["max_depth_mm"] < 0.7
    with open(out / "stiffness_map.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert row["status"] == "faulted" and row["stiffness_n_m"] == "nan"
    assert json.loads((out / "palpation.json").read_text())["fault"]["point"] == 0
    with open_recording(out / "palpation.mcap") as rec_file:  # finished, readable
        codes = [r["code"] for _, _, r in rec_file.iter(topics=("/events",))]
    assert "PALPATE_FORCE_LIMIT" in codes and "PALPATE_FAULT" in codes
    (peak,) = _contact_episodes(out / "palpation.mcap")
    # it stopped short of the planned 0.5 mm into the nodule (~550 N/m), however late the
    # loop saw the force: the press leads the samples only as far as the stiffness seen
    # leaves room below the limit (the limit applies to the sensed force, which errs by up
    # to its eq. 22 bound, force_bound_g)
    assert peak / 550.0 < 0.4e-3


def test_uncalibrated_run_warns(tmp_path, capsys):
    code, _ = _palpate(tmp_path, FAULT_SCAN, calibrated=False, extra=["--dry-run"])
    err = capsys.readouterr().err
    assert code == 0
    warnings = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and "no --calibration" in warnings[0]
