"""``calibrate`` on a bench recording made here (no simulator run): the board the recording
names goes into the file's [identity], and that file is refused on another board."""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from continuum_wrench.actuation.units import Calibration, LoadCellCalibration
from continuum_wrench.cli import main
from continuum_wrench.errors import CalibrationMismatchError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.experiments.calibration_io import (
    DEVICE_INFO_EVENT,
    RecordedBoard,
    load_bench_data,
    run_calibration,
)
from continuum_wrench.logging import McapRecorder, RecordingInfo
from continuum_wrench.sim_backend.plant import truth_robot

from .test_calibration_fit import FIT, HELD, _samples
from .test_calibration_identity import Board

BOARD = {"board_id": 0x5A1B, "counts_per_n": 100.0, "offset_counts": 2048}


def _record(path, boards, configs=HELD, run_params=None):
    """A bench.mcap as ``bench run`` writes it: robot, calibration, DEVICE_INFO, BENCH_STEP."""
    rng = np.random.default_rng(11)
    gain = 100.0 * (1 + 0.005 * rng.standard_normal(9))
    offset = 2048 + 2 * rng.standard_normal(9)
    samples = _samples(truth_robot(), configs, rng, gain, offset, 0.5, "C")
    robot = (
        resources.files("continuum_wrench.data")
        .joinpath("reference_robot.toml")
        .read_text(encoding="utf-8")
    )
    cal = replace(Calibration.default(), load_cells=LoadCellCalibration(9, (0.01,) * 9))
    info = RecordingInfo(robot, cal.to_toml(), run_params=run_params or {})
    rec = McapRecorder(path, metadata=info)
    t = 1
    for b in boards:
        rec.publish(
            "/events", t, {"level": "info", "code": DEVICE_INFO_EVENT, "text": json.dumps(b)}
        )
        t += 1
    for s in samples:
        d = {
            "config": s.config,
            "load_g": s.load_g,
            "positions_tare_m": np.asarray(s.positions_tare_m).tolist(),
            "counts_tare": np.asarray(s.counts_tare).tolist(),
            "positions_load_m": np.asarray(s.positions_load_m).tolist(),
            "counts_load": np.asarray(s.counts_load).tolist(),
            "applied_wrench": np.asarray(s.applied_wrench).tolist(),
        }
        rec.publish("/events", t, {"level": "info", "code": "BENCH_STEP", "text": json.dumps(d)})
        t += 1
    rec.close()
    return path


def test_the_recorded_board_is_the_files_and_another_board_is_refused(tmp_path, capsys):
    mcap = _record(tmp_path / "bench.mcap", [BOARD, BOARD])
    cal = tmp_path / "cal.toml"
    assert main(["calibrate", "--from", str(mcap), "--out", str(cal), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["identity"]["board_id"] == 0x5A1B and summary["notes"] == []
    after, before = summary["after"]["held_out"], summary["before"]["held_out"]
    assert after["force"]["std_g"] < 0.5 < before["force"]["std_g"]
    parsed = Calibration.from_toml(cal)
    assert parsed.identity is not None
    assert (parsed.identity.board_id, parsed.identity.counts_per_n) == (0x5A1B, 100.0)
    assert parsed.identity.fitted_utc.endswith("Z")
    digest = RobotModel.reference().digest()
    assert parsed.check_applies(digest, Board(0x5A1B, 100.0), source="cal.toml") == []
    with pytest.raises(CalibrationMismatchError, match="this board is 0x5A1B at 200 counts/N"):
        parsed.check_applies(digest, Board(0x5A1B, 200.0), source="cal.toml")


def test_a_recording_without_a_board_notes_it(tmp_path, capsys):
    mcap = _record(tmp_path / "bench.mcap", [])
    assert load_bench_data(mcap).device is None
    cal = tmp_path / "cal.toml"
    assert main(["calibrate", "--from", str(mcap), "--out", str(cal), "--fit", "kinematics"]) == 0
    err = capsys.readouterr().err
    assert "names no load-cell board" in err
    parsed = Calibration.from_toml(cal)
    assert parsed.identity is not None and parsed.identity.board_id is None


def test_the_board_may_come_in_run_params(tmp_path):
    mcap = _record(tmp_path / "bench.mcap", [], run_params={"device_info": BOARD})
    assert load_bench_data(mcap).device == RecordedBoard(0x5A1B, 100.0, 2048)
    both = _record(tmp_path / "b2.mcap", [BOARD], run_params={"device_info": BOARD})
    assert load_bench_data(both).device == RecordedBoard(0x5A1B, 100.0, 2048)


def test_two_boards_in_one_recording_are_refused(tmp_path, capsys):
    mcap = _record(tmp_path / "bench.mcap", [BOARD, {**BOARD, "board_id": 7}])
    assert main(["calibrate", "--from", str(mcap), "--out", str(tmp_path / "c.toml")]) == 2
    assert "DEVICE_INFO events name different boards" in capsys.readouterr().err


def test_bad_prior_option_is_named(tmp_path, capsys):
    mcap = tmp_path / "none.mcap"
    with pytest.raises(SystemExit) as info:
        main(["calibrate", "--from", str(mcap), "--out", "x", "--prior-std", "kapa=1"])
    assert info.value.code == 2
    assert "KEY one of kappa, theta_c_deg, gain, offset" in capsys.readouterr().err


@pytest.mark.slow
def test_cross_validation_leaves_each_fitted_configuration_out(tmp_path):
    """Four configurations fitted (C1-C4), C5 held out: each left-out configuration is
    predicted better than by the ideal kinematics."""
    data = load_bench_data(_record(tmp_path / "bench.mcap", [BOARD], FIT + HELD[2:]))
    _, summary = run_calibration(data, holdout=["C5"], cv=True)
    loco = summary["cross_validation"]["left_out"]
    assert list(loco) == ["C1", "C2", "C3", "C4"]
    for c, r in loco.items():
        assert r["after"]["force_std_g"] < 0.5 * r["before"]["force_std_g"], (c, r)
        assert r["after"]["moment_std_mNm"] < 0.5 * r["before"]["moment_std_mNm"], (c, r)
    assert not [w for w in summary["warnings"] if w.startswith("cross-validation")]
    _, plain = run_calibration(data, holdout=["C5"])
    assert plain["cross_validation"] is None
