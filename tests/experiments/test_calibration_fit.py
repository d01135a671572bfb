"""Calibration fitting on synthetic bench data from the simulated truth robot (pure)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.calibration import (
    BenchSample,
    fit_calibration,
    fitted_model,
    sensed_wrenches,
)
from continuum_wrench.sim_backend.plant import truth_robot

G0 = 9.80665
IDEAL = RobotModel.reference()
FIT = [[70, 170, 40, 60, 30, -90], [65, 0, 55, 90, 45, 30], [70, 60, 45, -150, 30, 120],
       [55, -120, 70, 30, 40, -60]]  # fmt: skip
HELD = [[60, -45, 30, 0, 10, 150], [50, 90, 75, 30, 10, 60], [60, -150, 60, 45, 10, 60]]


def _samples(truth, cfgs, rng, gain_cpn, offset, noise_counts, label):
    """Loads of 15-45 g at a 25 mm probe, counts as the simulated board reads them."""
    out = []
    for ci, c in enumerate(cfgs):
        q = IDEAL.joint_values(np.radians(c))  # moved with the ideal model, as the bench does
        terms = truth.statics_terms(truth.configuration(q))
        tau0 = truth.forces_from_terms(terms, np.zeros(6))
        ct = offset + gain_cpn * tau0 + noise_counts * rng.standard_normal(9)
        for m in (15.0, 25.0, 35.0, 45.0):
            f = np.array([0.0, 0.0, -m * 1e-3 * G0])
            w = np.concatenate([f, np.cross(0.025 * terms["tip_rot"][:, 2], f)])
            cl = offset + gain_cpn * truth.forces_from_terms(terms, w)
            cl = cl + noise_counts * rng.standard_normal(9)
            out.append(BenchSample(f"{label}{ci + 1}", m, q, ct, q, cl, w))
    return out


def test_recovers_table_ii_corrections_within_uncertainty():
    rng = np.random.default_rng(3)
    truth = truth_robot()
    gain = 200.0 * (1 + 0.005 * rng.standard_normal(9))
    offset = 2048 + 2 * rng.standard_normal(9)
    fit_s = _samples(truth, FIT, rng, gain, offset, 0.05, "K")
    held = _samples(truth, HELD, rng, gain, offset, 0.05, "C")
    # four configurations identify all 15 parameters; data_std: this data's error floor
    # (0.05 counts of noise, residual std about 0.005 g), so the prior barely weighs
    res = fit_calibration(
        IDEAL, fit_s, 1 / 200, 2048.0, ("kappa", "theta_c", "gain"), data_std=0.01
    )
    assert res.success and res.rank == 15 and not res.at_bound
    true_k = [s.kappa for s in truth.segments]
    true_t = [s.theta_c_rad for s in truth.segments]
    for t in range(3):
        assert abs(res.kappa[t] - true_k[t]) <= 3 * res.uncertainty(f"kappa_{t + 1}")
        assert abs(res.theta_c_rad[t] - true_t[t]) <= 3 * res.uncertainty(f"theta_c_{t + 1}")
        assert res.uncertainty(f"kappa_{t + 1}") < 0.01
    assert np.allclose(res.gain_n_per_count, 1 / gain, rtol=3e-3)
    model = fitted_model(IDEAL, res)
    wa = np.array([s.applied_wrench for s in held])
    before = sensed_wrenches(IDEAL, held, 1 / 200, 2048.0) - wa
    after = sensed_wrenches(model, held, res.gain_n_per_count, res.offset_counts) - wa
    assert np.std(after[:, :3]) < 0.1 * np.std(before[:, :3])
    assert np.std(after[:, 3:]) < 0.1 * np.std(before[:, 3:])


def test_offsets_from_untared_residuals():
    """Offsets are observable when the model explains the unloaded forces (gravity off)."""
    rng = np.random.default_rng(5)
    truth = truth_robot(gravity=False)
    offset = 2048 + 3 * rng.standard_normal(9)
    samples = _samples(truth, FIT + HELD, rng, np.full(9, 200.0), offset, 0.02, "K")
    corrected = IDEAL.with_corrections(
        [s.kappa for s in truth.segments], [s.theta_c_rad for s in truth.segments]
    )
    from dataclasses import replace

    corrected = replace(corrected, correction_shape="smooth")
    res = fit_calibration(corrected, samples, 1 / 200, 2048.0, ("offset",))
    err = np.abs(res.offset_counts - offset)
    assert np.all(err <= np.maximum(4 * res.std, 0.05)), (err, res.std)


NO_PRIOR = {"kappa": math.inf, "theta_c": math.inf, "gain": math.inf}


@pytest.fixture(scope="module")
def two_configs():
    """The bench's case: C1, C2 fitted and C3 held out, 100 counts/N, 0.5 counts of noise;
    the truth's mass is a model error that the gains can absorb on the fitted
    configurations only."""
    rng = np.random.default_rng(3)
    truth = truth_robot()
    gain = 100.0 * (1 + 0.005 * rng.standard_normal(9))
    offset = 2048 + 2 * rng.standard_normal(9)
    fit_s = _samples(truth, HELD[:2], rng, gain, offset, 0.5, "C")
    held = _samples(truth, HELD[2:], rng, gain, offset, 0.5, "H")
    wa = np.array([s.applied_wrench for s in held])
    before = sensed_wrenches(IDEAL, held, 1 / 100, 2048.0) - wa
    return fit_s, held, wa, before


def _held_out_std(res, held, wa):
    err = sensed_wrenches(fitted_model(IDEAL, res), held, res.gain_n_per_count, 2048.0) - wa
    return np.std(err[:, :3]) * 1e3 / G0, np.std(err[:, 3:]) * 1e3  # g, mN m


@pytest.mark.slow
def test_unidentified_gains_are_held_by_the_prior_not_sent_to_a_bound(two_configs):
    fit_s, held, wa, before = two_configs
    f0, m0 = np.std(before[:, :3]) * 1e3 / G0, np.std(before[:, 3:]) * 1e3
    groups = ("kappa", "theta_c", "gain")
    free = fit_calibration(IDEAL, fit_s, 1 / 100, 2048.0, groups, prior_std=NO_PRIOR)
    f_free, _ = _held_out_std(free, held, wa)
    assert free.at_bound and f_free > f0  # the failure of the issue: bounds, held-out worse
    res = fit_calibration(IDEAL, fit_s, 1 / 100, 2048.0, groups)
    f1, m1 = _held_out_std(res, held, wa)
    assert res.at_bound == () and res.rank < len(res.values)
    assert f1 < 0.2 * f0 and m1 < 0.2 * m0 and f1 < 0.5, (f0, f1, m0, m1)
    assert np.all(np.abs(res.gain_n_per_count * 100 - 1) < 0.02)  # within 2 prior sigmas
    # the prior's std is reported per parameter, gains in N/count as the values
    assert res.prior_std[res.names.index("gain_1")] == pytest.approx(0.01 / 100)
    assert res.prior_std[res.names.index("theta_c_1")] == pytest.approx(math.radians(10))
    corr = res.correlation
    assert np.allclose(corr, corr.T) and np.allclose(np.diag(corr), 1.0)
    assert np.all(np.abs(corr) <= 1.0 + 1e-9)


def test_a_prior_pulls_toward_the_nominal_values(two_configs):
    fit_s, _, _, _ = two_configs
    tight = fit_calibration(IDEAL, fit_s, 1 / 100, 2048.0, ("kappa",), prior_std={"kappa": 1e-4})
    loose = fit_calibration(IDEAL, fit_s, 1 / 100, 2048.0, ("kappa",), prior_std={"kappa": 10.0})
    assert np.all(np.abs(tight.kappa - 1.0) < 0.5 * np.abs(loose.kappa - 1.0)), (
        tight.kappa,
        loose.kappa,
    )


def test_bad_prior_and_data_std():
    with pytest.raises(InputError, match="prior_std for unknown"):
        fit_calibration(IDEAL, [], 1 / 200, 2048.0, ("kappa",), prior_std={"kapa": 0.1})
    with pytest.raises(InputError, match="fixes the group"):
        fit_calibration(IDEAL, [], 1 / 200, 2048.0, ("kappa",), prior_std={"kappa": 0.0})
    with pytest.raises(InputError, match="data_std"):
        fit_calibration(IDEAL, [], 1 / 200, 2048.0, ("kappa",), data_std=-1.0)


def test_bad_groups_and_data():
    with pytest.raises(InputError, match="unknown parameter group"):
        fit_calibration(IDEAL, [], 1 / 200, 2048.0, ("kappa", "gains"))
    with pytest.raises(InputError, match="at least one"):
        fit_calibration(IDEAL, [], 1 / 200, 2048.0)
    assert math.isfinite(G0)
