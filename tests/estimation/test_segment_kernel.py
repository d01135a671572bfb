"""One kernel, three users: the single-sample path (floats), the batch path (arrays, as the
model's kinematics and the batch estimate use it) and teleop's kinematics agree on random
configurations (the kinematics' own truth is the finite differences of test_kinematics)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.errors import NonFiniteError, OutOfRangeError, ShapeError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation import segment_kernel as kernel
from continuum_wrench.teleop.fastkin import FastKinematics
from tests.estimation import helpers

IDEAL = RobotModel.reference()
CORRECTED = IDEAL.with_corrections([1.076, 1.075, 1.132], np.radians([7.2, 7.3, 12.7]))
SMOOTH = RobotModel(
    CORRECTED.segments, gravity_m_s2=(0.0, 0.0, 0.0), corrected=True, correction_shape="smooth"
)

#: bends from straight (the series branch) to 85 deg, any bending plane
bends = st.one_of(st.floats(0.0, 0.02), st.floats(0.0, math.radians(85.0)))
configs = st.lists(st.tuples(bends, st.floats(-math.pi, math.pi)), min_size=3, max_size=3).map(
    lambda segs: [v for b, d in segs for v in (math.pi / 2 - b, d)]
)


def close(a, b, rel=1e-12):
    """Equal to ``rel`` of the larger array's scale (entries that vanish have no relative
    error of their own)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(np.max(np.abs(a)), np.max(np.abs(b)), 1e-300)
    assert np.max(np.abs(a - b)) <= rel * scale, np.max(np.abs(a - b)) / scale


def _jacobian(ch):
    return np.array(ch.columns).T


@settings(max_examples=150, deadline=None)
@given(st.lists(configs, min_size=1, max_size=4))
def test_floats_arrays_matrix_form_and_teleop_agree(psis):
    psi = np.array(psis)
    lengths = tuple(IDEAL.params.length.tolist())
    batch = kernel.chain(list(psi.T), lengths)  # (N,) arrays
    jx_model = IDEAL.jacobian_x(psi)  # the model: kinematics.stack on (N, n) arrays
    rot_model, pos_model = IDEAL.tip_pose(psi)
    for i, ps in enumerate(psis):
        one = kernel.chain(list(ps), lengths)  # floats
        assert all(isinstance(c, float) for col in one.columns for c in col)
        close(_jacobian(one), np.array(batch.columns)[:, :, i].T)
        close(_jacobian(one), jx_model[i])
        close(np.array(one.tip_rot).reshape(3, 3).T, rot_model[i])
        close(one.tip_pos, pos_model[i])
        for model in (IDEAL, CORRECTED, SMOOTH):
            r, p, j = FastKinematics(model).pose_and_jacobian(psi[i])
            close(j, jx_model[i])
            close(r, rot_model[i])
            close(p, pos_model[i])
            close(FastKinematics(model).joint_values(psi[i]), model.joint_values(psi[i]))


@settings(max_examples=150, deadline=None)
@given(configs, st.lists(st.floats(-5.0, 5.0), min_size=9, max_size=9))
def test_single_and_batch_estimates_agree(ps, ts):
    """The float path (one sample) and the array path (a batch holding it) give the same
    estimate; their difference grows with the condition number only."""
    for model in (IDEAL, CORRECTED):
        one = model.estimate_wrench(ps, ts)
        other = np.array([[math.pi / 2 - 0.4, 0.3, math.pi / 2 - 0.2, -1.0, math.pi / 2 - 0.5, 2]])
        psi = np.vstack([np.array([ps]), other])
        tau = np.vstack([np.array([ts]), np.linspace(-1.0, 1.0, 9)[None]])
        batch = model.estimate_wrench(psi, tau)
        assert bool(one.valid) == bool(batch.valid[0])
        rel = 1e-12 * max(1.0, float(batch.condition[0]) * 1e-2)
        close(one.condition, batch.condition[0], rel)
        close(one.wrench, batch.wrench[0], rel)
        close(one.sensitivity, batch.sensitivity[0], rel)


def test_series_and_quotients_meet_at_the_switch():
    """The series and the exact quotients agree across |eps| = SERIES_EPS, on floats and
    on arrays (each side of the switch)."""
    for eps in (kernel.SERIES_EPS * (1 - 1e-9), -kernel.SERIES_EPS * (1 - 1e-9)):
        below = kernel.coefficients(eps)
        above = kernel.coefficients(eps * (1 + 2e-9))
        close(below, above, 1e-8)
        arr = kernel.coefficients(np.array([eps, eps * (1 + 2e-9)]))
        close([x[0] for x in arr], below)
        close([x[1] for x in arr], above)
        close(kernel.centroid(eps), kernel.centroid(eps * (1 + 2e-9)), 1e-8)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("shape", ["ideal", "dead_band", "smooth"])
@pytest.mark.parametrize("mass", [0.0, 0.02])
def test_positions_statics_on_floats_equal_the_array_path(n, shape, mass):
    """RobotModel.positions_statics (the kernel on floats: the simulated plant's re-solve)
    gives what configuration, joint_values, statics_terms and forces_from_terms give on
    arrays, from straight (the series branch) to 85 deg, with and without gravity."""
    model = helpers.robot(n, mass=mass, corrected=shape != "ideal")
    if shape == "smooth":
        model = dataclasses.replace(model, correction_shape="smooth")
    rng = np.random.default_rng(n)
    psis = [helpers.psi_from_bends([0.0] * n, [0.0] * n), helpers.random_psi(rng, n, 0.0, 0.5)]
    psis += [helpers.random_psi(rng, n, 0.0, 85.0) for _ in range(15)]
    for psi in psis:
        q = model.joint_values(psi) + rng.normal(0.0, 1e-5, 3 * n)  # with a common mode
        fw = model.positions_statics(q)
        psi_ref = model.configuration(q[None])[0]  # the array path
        close(fw.psi, psi_ref, 1e-12)
        close(fw.residual, q - model.joint_values(psi_ref), 1e-9)
        ref = model.statics_terms(psi_ref)
        close(np.array(fw.columns).T, ref["jx"])
        close(fw.grad, ref["grad"], 1e-9)
        jq = np.zeros((3 * n, 2 * n))
        for k, (dth, dde) in enumerate(fw.jq):
            for t in range(k, n):
                jq[3 * t : 3 * t + 3, 2 * k] = dth
                jq[3 * t : 3 * t + 3, 2 * k + 1] = dde
        close(jq, ref["jq"])
        close(np.array(fw.tip_rot).reshape(3, 3).T, ref["tip_rot"])
        close(fw.tip_pos, ref["tip_pos"])
        wrench = np.concatenate([rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.01, 3)])
        close(
            model.forces_from_positions_statics(fw, wrench),
            model.forces_from_terms(ref, wrench),
            1e-9,
        )


def test_positions_statics_refuse_bad_positions():
    model = helpers.robot(3, mass=0.02)
    q = model.joint_values(helpers.psi_from_bends([30.0, 20.0, 10.0], [0.0, 90.0, -90.0]))
    with pytest.raises(NonFiniteError, match=r"index \(4,\)"):
        model.positions_statics(np.where(np.arange(9) == 4, np.nan, q))
    with pytest.raises(ShapeError, match="shape"):
        model.positions_statics(q[:8])
    with pytest.raises(ShapeError, match="shape"):
        model.positions_statics(np.stack([q, q]))
    far = model.joint_values(helpers.psi_from_bends([30.0, 20.0, 10.0], [0.0, 0.0, 0.0])) * 1.0
    far[3:6] += far[3:6] * 20.0  # segment 2 bent far past its 90 deg limit
    with pytest.raises(OutOfRangeError, match="segment 2"):
        model.positions_statics(far)


@pytest.mark.parametrize("shape", ["ideal", "dead_band", "smooth"])
def test_one_configuration_on_floats_equals_the_array_path(shape):
    """RobotModel.configuration of one q (the kernel on floats: the live estimator's path at
    each new set of positions) agrees with the same q in a batch (the kernel on arrays)
    within rounding, from straight to 85 deg (math.atan2 and numpy's arctan2 differ in the
    last bit on some inputs)."""
    model = helpers.robot(3, corrected=shape != "ideal")
    if shape == "smooth":
        model = dataclasses.replace(model, correction_shape="smooth")
    rng = np.random.default_rng(5)
    psis = np.stack([helpers.random_psi(rng, 3, 0.0, 85.0) for _ in range(40)])
    psis[0] = helpers.psi_from_bends([0.0] * 3, [0.0] * 3)
    qs = model.joint_values(psis) + rng.normal(0.0, 1e-5, (40, 9))
    batch = model.configuration(qs)
    for q, row in zip(qs, batch, strict=True):
        one = model.configuration(q)
        assert one.shape == (6,)
        close(one, model.configuration(q[None])[0], 1e-15)
        close(one, row, 1e-15)
    with pytest.raises(NonFiniteError, match=r"index \(2,\)"):
        model.configuration(np.where(np.arange(9) == 2, np.inf, qs[1]))
