"""One kernel, three users: the single-sample path (floats), the batch path (arrays, as the
model's kinematics and the batch estimate use it) and teleop's kinematics agree on random
configurations (the kinematics' own truth is the finite differences of test_kinematics)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation import segment_kernel as kernel
from continuum_wrench.teleop.fastkin import FastKinematics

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
