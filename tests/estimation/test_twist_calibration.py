"""Calibrating the twist estimator's stiffness (estimation.calibration with ``stiffness``):
bench samples made by the reduced model itself give its stiffness back."""

from __future__ import annotations

import numpy as np
import pytest

from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.calibration import (
    BenchSample,
    fit_calibration,
    fitted_twist,
    sensed_wrenches,
)
from continuum_wrench.estimation.twist import TwistModel, nominal_stiffness
from tests.estimation.test_twist import PSI_C1, PSI_C2, forward

GAIN = 0.01  # N per count


def _samples(tm: TwistModel) -> list[BenchSample]:
    out = []
    loads = {
        "C1": [(0.0, 0.0, -1.0), (0.0, 1.0, 0.0)],
        "C2": [(1.0, 0.0, 0.0), (0.0, -1.0, 0.0)],
    }
    for name, psi in (("C1", PSI_C1), ("C2", PSI_C2)):
        q = tm.model.joint_values(psi)
        tare = forward(tm, q, np.zeros(6), -1.0)
        for d in loads[name]:
            for g in (20.0, 40.0):
                f = g * 1e-3 * 9.80665 * np.array(d)
                w = np.concatenate([f, 0.025 * np.cross([0.0, 0.0, 1.0], f)])
                tau = forward(tm, q, w, -1.0)
                out.append(BenchSample(name, g, q, tare / GAIN, q, tau / GAIN, w))
    return out


def test_the_fit_finds_the_stiffness_the_data_were_made_with() -> None:
    model = RobotModel.reference()
    nominal = nominal_stiffness(model)
    true = nominal.scaled(ei=1.1, gj=3.0)
    samples = _samples(TwistModel(model, true))
    start = nominal.scaled(gj=2.0)
    before = sensed_wrenches(model, samples, GAIN, 0.0, stiffness=start)
    applied = np.array([s.applied_wrench for s in samples])
    fit = fit_calibration(model, samples, GAIN, 0.0, ("ei", "gj"), stiffness=start)
    assert fit.success and fit.stiffness is not None
    np.testing.assert_allclose(fit.stiffness.ei_nm2, true.ei_nm2, rtol=0.02)
    np.testing.assert_allclose(fit.stiffness.gj_nm2[:2], true.gj_nm2[:2], rtol=0.05)
    after = sensed_wrenches(model, samples, GAIN, 0.0, stiffness=fit.stiffness)
    assert np.abs(after - applied).max() < 0.05 * np.abs(before - applied).max()
    assert fit.stiffness_std.shape == (9,) and np.all(fit.stiffness_std > 0)
    assert fit.stiffness_std[6] == pytest.approx(0.5)  # compliance not fitted: its prior
    est = fitted_twist(model, fit)
    assert isinstance(est, TwistModel) and est.stiffness == fit.stiffness


def test_stiffness_groups_need_the_twist_estimator() -> None:
    model = RobotModel.reference()
    samples = _samples(TwistModel(model, nominal_stiffness(model).scaled(gj=3.0)))[:2]
    with pytest.raises(InputError, match="twist estimator"):
        fit_calibration(model, samples, GAIN, 0.0, ("gain", "gj"))
