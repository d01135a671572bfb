"""cal.toml: the [kinematics] table beside the load-cell calibration; [identity] and [fit];
writing it (``Calibration.to_toml`` / ``save``) and reading it back."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.actuation.units import (
    Calibration,
    CalibrationIdentity,
    EncoderScale,
    FitRecord,
    HeldOutStats,
    KinematicCorrections,
    LoadCellCalibration,
)
from continuum_wrench.errors import BadValueError, InputError, MissingKeyError, UnknownKeyError
from continuum_wrench.estimation import RobotModel

KIN = {"kappa": [1.076, 1.075, 1.132], "theta_c_deg": [7.2, 7.3, 12.7]}


def test_kinematics_table_applies_to_the_model():
    cal = Calibration.from_mapping({"kinematics": {**KIN, "correction_shape": "smooth"}})
    model = cal.apply_kinematics(RobotModel.reference())
    assert model.corrected and model.correction_shape == "smooth"
    assert [s.kappa for s in model.segments] == KIN["kappa"]
    assert [math.degrees(s.theta_c_rad) for s in model.segments] == pytest.approx(
        KIN["theta_c_deg"]
    )
    plain = Calibration.from_mapping({})
    assert plain.kinematics is None
    assert plain.apply_kinematics(RobotModel.reference()) == RobotModel.reference()


def test_kinematics_default_shape_is_the_model_reading():
    cal = Calibration.from_mapping({"kinematics": KIN})
    assert cal.kinematics is not None and cal.kinematics.correction_shape == "dead_band"


@pytest.mark.parametrize(
    ("table", "error", "match"),
    [
        ({**KIN, "theta_c_rad": [0, 0, 0]}, UnknownKeyError, "theta_c_rad"),
        ({"kappa": KIN["kappa"]}, MissingKeyError, "theta_c_deg"),
        ({**KIN, "kappa": [1.0, 1.0]}, BadValueError, "list of 3"),
        ({**KIN, "kappa": [1.0, 3.0, 1.0]}, BadValueError, r"kappa\[1\]"),
        ({**KIN, "correction_shape": "cubic"}, BadValueError, "correction_shape"),
    ],
)
def test_bad_kinematics_named(table, error, match):
    with pytest.raises(error, match=match):
        Calibration.from_mapping({"kinematics": table})


# ---------------------------------------------------------------- writing: to_toml / save
def _same(a: Calibration, b: Calibration) -> None:
    """Equal to the bit, but theta_c (written in degrees) to the last bits."""
    assert (a.encoder, a.load_cells, a.identity, a.fit) == (
        b.encoder,
        b.load_cells,
        b.identity,
        b.fit,
    )
    assert (a.kinematics is None) == (b.kinematics is None)
    if a.kinematics is not None and b.kinematics is not None:
        assert a.kinematics.kappa == b.kinematics.kappa
        assert a.kinematics.correction_shape == b.kinematics.correction_shape
        assert a.kinematics.theta_c_rad == pytest.approx(
            b.kinematics.theta_c_rad, rel=1e-14, abs=1e-300
        )


def _floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


_text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs", "Cc")), max_size=12)


@st.composite
def calibrations(draw):
    nseg = draw(st.integers(1, 3))
    n = 3 * nseg
    enc = EncoderScale(
        n,
        draw(_floats(1e-6, 1.0)),
        draw(_floats(1e-3, 1e4)),
        draw(_floats(1.0, 1e9)),
        tuple(draw(st.lists(st.integers(-(1 << 19), (1 << 19) - 1), min_size=n, max_size=n))),
    )
    gains = draw(st.lists(_floats(-1e3, 1e3).filter(lambda g: g != 0), min_size=n, max_size=n))
    lc = LoadCellCalibration(
        n,
        tuple(gains),
        tuple(draw(st.lists(_floats(-1e6, 1e6), min_size=n, max_size=n))),
        tuple(draw(st.lists(_floats(-1e4, 1e4), min_size=n, max_size=n))),
    )
    kin = None
    if draw(st.booleans()):
        kin = KinematicCorrections(
            tuple(draw(st.lists(_floats(0.5, 2.0), min_size=nseg, max_size=nseg))),
            tuple(
                math.radians(d)
                for d in draw(st.lists(_floats(-44.9, 44.9), min_size=nseg, max_size=nseg))
            ),
            draw(st.sampled_from(["smooth", "dead_band"])),
        )
    ident = None
    if draw(st.booleans()):
        board = draw(st.one_of(st.none(), st.integers(0, 2**32 - 1)))
        ident = CalibrationIdentity(
            draw(st.text("0123456789abcdef", min_size=1, max_size=64)),
            draw(_text.filter(bool)),
            board,
            None if board is None else draw(_floats(1e-3, 1e6)),
        )
    fit = None
    if draw(st.booleans()):
        p = draw(st.integers(0, 4))
        nums = st.lists(_floats(-1e9, 1e9), min_size=p, max_size=p)
        fit = FitRecord(
            groups=tuple(draw(st.lists(_text, max_size=3))),
            parameters=tuple(draw(st.lists(_text, min_size=p, max_size=p))),
            values=tuple(draw(nums)),
            std=tuple(draw(nums)),
            prior_std=tuple(draw(nums)),
            correlation=tuple(tuple(draw(nums)) for _ in range(p)) if draw(st.booleans()) else (),
            fitted_configs=tuple(draw(st.lists(_text, max_size=3))),
            holdout=tuple(draw(st.lists(_text, max_size=3))),
            holdout_stats=tuple(
                HeldOutStats(draw(_text), *draw(st.tuples(*[_floats(-1e6, 1e6)] * 4)))
                for _ in range(draw(st.integers(0, 2)))
            ),
            residual_std=draw(_floats(0.0, 1e6)),
            rank=draw(st.integers(0, 100)),
            condition=draw(_floats(1.0, 1e300)),
            warnings=tuple(draw(st.lists(_text, max_size=2))),
        )
    return nseg, Calibration(enc, lc, kin, ident, fit)


@given(calibrations(), _text)
def test_to_toml_reads_back_the_same_calibration(case, header):
    nseg, cal = case
    text = cal.to_toml(header)
    _same(Calibration.from_mapping(tomllib.loads(text), nseg), cal)


def test_save_and_from_toml_round_trip_a_fitted_file(tmp_path):
    cal = replace(
        Calibration.from_mapping({"kinematics": {**KIN, "correction_shape": "smooth"}}),
        identity=CalibrationIdentity("c7e858222e97767a", "2026-12-17T15:00:00Z", 0x5A1B, 100.0),
        fit=FitRecord(
            groups=("kappa",),
            parameters=("kappa_1", "kappa_2", "kappa_3"),
            values=(1.07, 1.08, 1.13),
            std=(0.005, math.inf, 0.01),
            prior_std=(0.2, 0.2, 0.2),
            correlation=((1.0, 0.5, 0.0), (0.5, 1.0, 0.0), (0.0, 0.0, 1.0)),
            fitted_configs=("C1", "C2"),
            holdout=("C3",),
            holdout_stats=(
                HeldOutStats("C3", 0.1, -0.02, 0.03, 0.0),
                HeldOutStats("*", 0.1, -0.02, 0.03, 0.0),
            ),
            residual_std=0.012,
            rank=3,
            condition=math.nan,
            warnings=('a "quoted" \\ warning',),
        ),
    )
    path = tmp_path / "cal.toml"
    cal.save(path, header="fitted by a test")
    text = path.read_text()
    assert text.startswith("# fitted by a test\n") and "board_id = 23067  # 0x5A1B" in text
    back = Calibration.from_toml(path)
    assert math.isnan(back.fit.condition) and back.fit.std[1] == math.inf
    _same(back, replace(cal, fit=replace(cal.fit, condition=back.fit.condition)))
    assert back.fit.held_out("C3").force_std_g == 0.1 and back.fit.held_out("C9") is None
    with pytest.raises(InputError, match="cannot write calibration"):
        cal.save(tmp_path / "no" / "such" / "dir.toml")


def test_default_calibration_text_is_the_recordings_copy():
    """No [identity], [kinematics] or [fit]: the sections daq.runner.calibration_toml writes."""
    text = Calibration.default().to_toml()
    assert text.splitlines()[0] == "[encoder]" and "[identity]" not in text and "[fit]" not in text
    assert Calibration.from_mapping(tomllib.loads(text)) == Calibration.default()


@pytest.mark.parametrize(
    ("table", "error", "match"),
    [
        ({"parameters": ["a"]}, MissingKeyError, "groups"),
        ({"groups": [], "parameters": ["a"], "values": [1.0, 2.0]}, BadValueError, "values has 2"),
        ({"groups": [], "values": ["x"]}, BadValueError, r"values\[0\]"),
        ({"groups": [], "rank": -1}, BadValueError, "rank"),
        ({"groups": [], "holdout_stats": [{"config": "C3"}]}, MissingKeyError, "force_std_g"),
        ({"groups": [], "seed": 1}, UnknownKeyError, "seed"),
    ],
)
def test_bad_fit_tables_are_named(table, error, match):
    with pytest.raises(error, match=match):
        Calibration.from_mapping({"fit": table})
