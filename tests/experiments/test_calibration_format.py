"""cal.toml: the [kinematics] table beside the load-cell calibration."""

from __future__ import annotations

import math

import pytest

from continuum_wrench.actuation.units import Calibration
from continuum_wrench.errors import BadValueError, MissingKeyError, UnknownKeyError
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
