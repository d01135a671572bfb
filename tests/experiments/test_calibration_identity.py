"""A calibration knows what it was fitted for: the robot's digest and the load-cell board;
``Calibration.check_applies`` refuses another robot or board unless forced."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import pytest

from continuum_wrench.actuation.units import Calibration, CalibrationIdentity
from continuum_wrench.cli import RUN_FAILURES
from continuum_wrench.errors import (
    BadValueError,
    CalibrationMismatchError,
    ConfigError,
    MissingKeyError,
    UnknownKeyError,
)
from continuum_wrench.estimation import RobotModel

from .test_experiments_e2e import TRUE_CAL

REF = RobotModel.reference()


@dataclass(frozen=True)
class Board:
    """What a board reports (the fields of ``actuation.messages.DeviceInfo`` used here)."""

    board_id: int
    counts_per_n: float
    offset_counts: int = 2048


def _fitted(board_id: int | None = 0x5A1B, cpn: float | None = 100.0) -> Calibration:
    ident = CalibrationIdentity(REF.digest(), "2026-12-17T15:00:00Z", board_id, cpn)
    return replace(Calibration.default(), identity=ident)


def test_digest_is_stable_short_hex():
    # a fixed value: the same on every run and platform (sha256 of a canonical text)
    assert REF.digest() == "c7e858222e97767a"
    assert RobotModel.reference().digest() == REF.digest()


def test_digest_ignores_the_corrections_a_calibration_fits():
    corrected = REF.with_corrections([1.076, 1.075, 1.132], [0.12, 0.13, 0.22])
    assert corrected.digest() == REF.digest()
    assert replace(REF, name="other", max_condition=1e6).digest() == REF.digest()


@pytest.mark.parametrize(
    "field",
    [
        "length_m",
        "outer_diameter_m",
        "inner_diameter_m",
        "youngs_modulus_pa",
        "bend_limit_rad",
    ],
)
@pytest.mark.parametrize("segment", [0, 2])
def test_digest_changes_with_each_parameter(field, segment):
    seg = REF.segments[segment]
    value = getattr(seg, field)
    changed = replace(seg, **{field: value + max(abs(value) * 1e-6, 1e-9)})
    segs = list(REF.segments)
    segs[segment] = changed
    assert replace(REF, segments=tuple(segs)).digest() != REF.digest()


def test_digest_changes_with_robot_level_parameters():
    assert replace(REF, pitch_radius_m=3.1e-3).digest() != REF.digest()
    assert replace(REF, gravity_m_s2=(0.0, 0.0, -9.80665)).digest() != REF.digest()
    seg = replace(REF.segments[1], mass_per_length_kg_m=1e-3)
    moved = replace(REF, segments=(REF.segments[0], seg, REF.segments[2]))
    assert moved.digest() != REF.digest()


def test_matching_robot_and_board_apply_without_warnings():
    assert _fitted().check_applies(REF.digest(), Board(0x5A1B, 100.0), source="cal.toml") == []


def test_other_counts_per_n_is_refused_naming_both():
    cal = _fitted()
    with pytest.raises(CalibrationMismatchError) as info:
        cal.check_applies(REF.digest(), Board(0x5A1B, 200.0), force=False, source="cal.toml")
    assert str(info.value) == (
        "calibration cal.toml was fitted on board 0x5A1B at 100 counts/N; this board is "
        "0x5A1B at 200 counts/N (use --force to apply it anyway)"
    )
    assert "\n" not in str(info.value)


def test_other_board_and_other_robot_are_refused():
    cal = _fitted()
    with pytest.raises(CalibrationMismatchError, match="this board is 0x0007 at 100 counts/N"):
        cal.check_applies(REF.digest(), Board(7, 100.0), source="cal.toml")
    other = replace(REF, pitch_radius_m=3.5e-3).digest()
    with pytest.raises(CalibrationMismatchError, match=f"this robot is {other}"):
        cal.check_applies(other, Board(0x5A1B, 100.0), source="cal.toml")


def test_forced_applies_with_a_warning():
    warnings = _fitted().check_applies(
        REF.digest(), Board(0x5A1B, 200.0), force=True, source="cal.toml"
    )
    assert len(warnings) == 1
    assert "fitted on board 0x5A1B at 100 counts/N" in warnings[0]
    assert "applied anyway" in warnings[0]


def test_the_refusal_is_a_refusal_exit_2():
    assert issubclass(CalibrationMismatchError, ConfigError)
    assert not issubclass(CalibrationMismatchError, RUN_FAILURES)


def test_a_file_without_identity_is_accepted_with_a_warning():
    old = Calibration.from_mapping({"load_cells": {"gain_n_per_count": 0.01}})
    warnings = old.check_applies(REF.digest(), Board(1, 100.0), source="old.toml")
    assert len(warnings) == 1 and "has no [identity] table" in warnings[0]


def test_the_tests_true_cal_on_a_200_count_board_warns_of_its_gain(tmp_path):
    path = tmp_path / "true.toml"
    path.write_text(TRUE_CAL)
    cal = Calibration.from_toml(path)
    warnings = cal.check_applies(REF.digest(), Board(1, 200.0), source=str(path))
    assert len(warnings) == 2
    assert f"calibration {path} reads 100 counts/N; this board is 0x0001 at 200" in warnings[1]


def test_a_board_without_identity_or_a_file_without_board_warns():
    w = _fitted().check_applies(REF.digest(), None, source="cal.toml")
    assert w == [
        "the board reports no identity: calibration cal.toml (fitted on board 0x5A1B at "
        "100 counts/N) is not checked against it"
    ]
    w2 = _fitted(None, None).check_applies(REF.digest(), Board(1, 100.0), source="cal.toml")
    assert len(w2) == 1 and "records no board identity" in w2[0]


def test_counts_per_n_compares_to_wire_precision():
    cal = _fitted(cpn=100.0)
    assert cal.check_applies(REF.digest(), Board(0x5A1B, 100.0 * (1 + 1e-9))) == []


@pytest.mark.parametrize(
    ("table", "error", "match"),
    [
        ({"fitted_utc": "2026-01-01T00:00:00Z"}, MissingKeyError, "robot_digest"),
        ({"robot_digest": "ABC", "fitted_utc": "x"}, BadValueError, "lower-case hex"),
        (
            {"robot_digest": "ab", "fitted_utc": "x", "board_id": 1},
            MissingKeyError,
            "both board_id and counts_per_n",
        ),
        (
            {"robot_digest": "ab", "fitted_utc": "x", "board_id": -1, "counts_per_n": 1.0},
            BadValueError,
            "board_id",
        ),
        (
            {"robot_digest": "ab", "fitted_utc": "x", "board_id": 1, "counts_per_n": math.inf},
            BadValueError,
            "counts_per_n",
        ),
        ({"robot_digest": "ab", "fitted_utc": "x", "serial": 3}, UnknownKeyError, "serial"),
    ],
)
def test_bad_identity_tables_are_named(table, error, match):
    with pytest.raises(error, match=match):
        Calibration.from_mapping({"identity": table})
