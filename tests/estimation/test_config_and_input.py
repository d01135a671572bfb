"""Robot configuration files and bad input: typed errors with clear messages."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from continuum_wrench.errors import (
    BadValueError,
    ConfigError,
    InputError,
    MissingKeyError,
    NonFiniteError,
    OutOfRangeError,
    ShapeError,
    UnknownKeyError,
)
from continuum_wrench.estimation import RobotModel

GOOD = """
[robot]
name = "two-segment test robot"
pitch_radius_m = 2.5e-3

[[segment]]
length_m = 0.040
outer_diameter_m = 0.8e-3
inner_diameter_m = 0.6e-3
youngs_modulus_pa = 60e9

[[segment]]
length_m = 0.030
outer_diameter_m = 0.5e-3
inner_diameter_m = 0.0
youngs_modulus_pa = 60e9
bend_limit_deg = 120
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.toml"
    p.write_text(text)
    return p


def test_reference_is_table_ii():
    model = RobotModel.reference()
    assert model.n_segments == 3
    assert [s.length_m for s in model.segments] == [0.050, 0.040, 0.030]
    assert model.pitch_radius_m == 3.0e-3
    assert not model.corrected
    assert all(s.mass_per_length_kg_m == 0.0 for s in model.segments)
    corr = RobotModel.reference(corrected=True)
    assert corr.corrected
    assert [s.kappa for s in corr.segments] == [1.076, 1.075, 1.132]
    assert [round(math.degrees(s.theta_c_rad), 6) for s in corr.segments] == [7.2, 7.3, 12.7]
    seg3 = model.segments[2]
    assert seg3.second_moment_m4 == pytest.approx(math.pi * 0.406e-3**4 / 64)


def test_from_toml_any_n(tmp_path):
    model = RobotModel.from_toml(write(tmp_path, GOOD))
    assert model.n_segments == 2
    assert model.segments[1].bend_limit_rad == pytest.approx(math.radians(120))
    psi = np.array([1.0, 0.2, 0.5, -0.3])
    assert model.jacobian_x(psi).shape == (6, 4)
    assert model.joint_values(psi).shape == (6,)


@pytest.mark.parametrize(
    ("edit", "error", "words"),
    [
        (("length_m = 0.040", "length_mm = 40"), UnknownKeyError, ["length_mm", "length_m"]),
        (("length_m = 0.040", "length_m = 40"), BadValueError, ["length_m", "metres"]),
        (
            ("youngs_modulus_pa = 60e9\n\n[[", "youngs_modulus_pa = 60\n\n[["),
            BadValueError,
            ["youngs_modulus_pa", "pascals"],
        ),
        (("pitch_radius_m = 2.5e-3", ""), MissingKeyError, ["pitch_radius_m"]),
        (
            ("inner_diameter_m = 0.6e-3", "inner_diameter_m = 0.9e-3"),
            BadValueError,
            ["inner_diameter_m", "smaller"],
        ),
        (("length_m = 0.040", 'length_m = "forty"'), BadValueError, ["length_m", "number"]),
        (("bend_limit_deg = 120", "bend_limit_rad = 2"), UnknownKeyError, ["bend_limit_rad"]),
        (("[robot]", "[robots]"), UnknownKeyError, ["robots"]),
    ],
)
def test_bad_config_names_the_problem(tmp_path, edit, error, words):
    text = GOOD.replace(edit[0], edit[1], 1)
    assert text != GOOD
    with pytest.raises(error) as info:
        RobotModel.from_toml(write(tmp_path, text))
    for w in words:
        assert w in str(info.value)


def test_missing_and_unparsable_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        RobotModel.from_toml(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        RobotModel.from_toml(write(tmp_path, "[robot\npitch"))
    with pytest.raises(ConfigError, match="segment"):
        RobotModel.from_toml(write(tmp_path, "[robot]\npitch_radius_m = 3e-3\nsegment = []\n"))


def test_bad_arrays_are_typed_errors():
    model = RobotModel.reference()
    psi = np.radians([60, -45, 30, 0, 10, 150])
    with pytest.raises(ShapeError, match=r"psi must have shape \(\.\.\., 6\)"):
        model.jacobian_x(psi[:5])
    with pytest.raises(ShapeError, match="tau"):
        model.estimate_wrench(psi, np.zeros(8))
    with pytest.raises(NonFiniteError, match="psi"):
        model.estimate_wrench(np.where(np.arange(6) == 2, np.nan, psi), np.zeros(9))
    with pytest.raises(NonFiniteError, match="tau"):
        model.estimate_wrench(psi, np.array([0.0] * 8 + [np.inf]))
    with pytest.raises(NonFiniteError):
        model.estimate_wrench(psi[None], np.full((1, 9), np.nan))
    with pytest.raises(InputError, match="numeric"):
        model.tip_pose(["a"] * 6)
    with pytest.raises(ShapeError, match="wrench"):
        model.backbone_forces(psi, np.zeros(5))
    with pytest.raises(ShapeError, match="batch shapes"):
        model.estimate_wrench(np.stack([psi] * 3), np.zeros((2, 9)))
    with pytest.raises(InputError, match="length_unit"):
        model.performance_index(psi, length_unit=0.0)


def test_bend_outside_limits_is_out_of_range():
    model = RobotModel.reference()
    psi = np.radians([60, -45, -40, 0, 10, 150])  # segment 2 bent 130 deg
    with pytest.raises(OutOfRangeError, match=r"segment 2.*bend limit"):
        model.estimate_wrench(psi, np.zeros(9))
    with pytest.raises(OutOfRangeError):
        model.tip_pose(psi)
    with pytest.raises(OutOfRangeError, match="segment 1"):
        model.configuration(np.array([0.01, -0.005, -0.005] + [0.0] * 6))


def test_errors_are_value_errors_too():
    assert issubclass(ShapeError, ValueError)
    assert issubclass(BadValueError, ValueError)


def test_with_corrections_makes_a_corrected_copy():
    model = RobotModel.reference()
    corr = model.with_corrections([1.1, 1.0, 1.2], np.radians([5.0, 0.0, 10.0]))
    assert corr.corrected and not model.corrected
    assert corr.segments[0].kappa == 1.1
    psi = np.radians([60, -45, 30, 0, 10, 150])
    assert not np.allclose(corr.joint_values(psi), model.joint_values(psi))
    with pytest.raises(ShapeError):
        model.with_corrections([1.0, 1.0], [0.0, 0.0, 0.0])
