"""The controller's kinematics: the scalar fast path against the model, J_u by differences."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.daq.motion import bend_vectors, psi_from_bend_vectors
from continuum_wrench.estimation import RobotModel
from continuum_wrench.teleop.fastkin import (
    FastKinematics,
    mat_mul,
    mat_mul_t,
    mat_t_vec,
    mat_vec,
    quat_rot,
    rot_exp,
    rot_log,
    rot_of,
    rot_quat,
)
from continuum_wrench.teleop.kinematics import (
    bend_floor,
    dls,
    jacobian_u,
    matrix_to_quat,
    quat_to_matrix,
    rotation_exp,
    rotation_log,
)

MODEL = RobotModel.reference()
FK = FastKinematics(MODEL)

psis = st.lists(st.floats(0.0, 1.5), min_size=3, max_size=3).flatmap(
    lambda bends: st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3).map(
        lambda deltas: np.array(
            [v for b, d in zip(bends, deltas, strict=True) for v in (np.pi / 2 - b, d)]
        )
    )
)


@settings(max_examples=200, deadline=None)
@given(psis)
def test_fast_kinematics_equal_the_model(psi):
    r, p, j = FK.pose_and_jacobian(psi)
    rm, pm = MODEL.tip_pose(psi)
    assert np.allclose(r, rm, atol=1e-13) and np.allclose(p, pm, atol=1e-15)
    assert np.allclose(j, MODEL.jacobian_x(psi), atol=1e-13)
    assert np.allclose(FK.joint_values(psi), MODEL.joint_values(psi), atol=1e-16)
    # the controller's float path: the same numbers, no arrays
    r9, p3, cols = FK.pose_lists(psi.tolist())
    assert np.allclose(np.reshape(r9, (3, 3)), rm, atol=1e-13) and np.allclose(p3, pm, atol=1e-15)
    assert np.allclose(np.array(cols).T, j, atol=1e-13)
    assert FK.pose_lists(psi.tolist(), jacobian=False)[2] is None
    assert np.allclose(FK.joint_list(psi.tolist()), MODEL.joint_values(psi), atol=1e-16)


def _pose_u(u, hint):
    psi = psi_from_bend_vectors(u, hint)
    r, p, _ = FK.pose_and_jacobian(psi, jacobian=False)
    return r, p


@settings(max_examples=60, deadline=None)
@given(psis)
def test_jacobian_u_matches_finite_differences(psi):
    psi_e = bend_floor(psi, np.radians(0.05))
    _, _, j = FK.pose_and_jacobian(psi_e)
    ju = jacobian_u(j, psi_e)
    u0 = bend_vectors(psi_e)
    hint = psi_e[1::2]
    r0, p0 = _pose_u(u0, hint)
    h = 1e-7
    for col in range(6):
        du = np.zeros(6)
        du[col] = h
        r1, p1 = _pose_u(u0 + du.reshape(3, 2), hint)
        v = (p1 - p0) / h
        w = rotation_log(r1 @ r0.T) / h
        assert np.allclose(ju[:3, col], v, atol=2e-6), col
        assert np.allclose(ju[3:, col], w, atol=2e-5), col


def test_jacobian_u_is_regular_at_straight():
    psi = np.array([np.pi / 2, 0.3] * 3)
    psi_e = bend_floor(psi, np.radians(0.05))
    _, _, j = FK.pose_and_jacobian(psi_e)
    ju = jacobian_u(j, psi_e)
    assert np.all(np.isfinite(ju))
    # at straight every bend direction of each segment moves the tip sideways
    s = np.linalg.svd(ju[:3], compute_uv=False)
    assert s[1] > 1e-3  # x and y reachable: not only the current bending plane


def test_rotations_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        w = rng.normal(size=3)
        w *= rng.uniform(0, 3.1) / np.linalg.norm(w)
        r = rotation_exp(w)
        assert np.allclose(rotation_log(r), w, atol=1e-9)
        q = matrix_to_quat(r)
        assert np.allclose(quat_to_matrix(*q), r, atol=1e-12)


def test_float_rotations_equal_the_array_ones():
    rng = np.random.default_rng(4)
    # a random axis at random angles, angles near 0 and near pi (the branches of the log)
    angles = [*rng.uniform(0, 3.1, 40), 0.0, 1e-10, 1e-5, np.pi - 1e-7, np.pi]
    for ang in angles:
        w = rng.normal(size=3)
        w *= ang / np.linalg.norm(w)
        r = rotation_exp(w)
        r9 = rot_exp(*w.tolist())
        assert np.allclose(np.reshape(r9, (3, 3)), r, atol=1e-15)
        assert rot_of(r) == tuple(r.reshape(9).tolist())
        assert np.allclose(rot_log(r9), rotation_log(r), atol=1e-12)
        assert np.allclose(rot_quat(r9), matrix_to_quat(r), atol=1e-15)
        q = rng.normal(size=4)
        assert np.allclose(np.reshape(quat_rot(*q.tolist()), (3, 3)), quat_to_matrix(*q))
        a, b = rotation_exp(rng.normal(size=3)), r
        a9, v = rot_of(a), rng.normal(size=3)
        assert np.allclose(np.reshape(mat_mul(a9, r9), (3, 3)), a @ b, atol=1e-15)
        assert np.allclose(np.reshape(mat_mul_t(a9, r9), (3, 3)), a @ b.T, atol=1e-15)
        assert np.allclose(mat_vec(a9, *v), a @ v, atol=1e-15)
        assert np.allclose(mat_t_vec(a9, *v), a.T @ v, atol=1e-15)
    # matrix_to_quat's other branches (trace <= 0): rotations by pi about each axis
    for axis in np.eye(3):
        r = rotation_exp(np.pi * axis)
        assert np.allclose(rot_quat(rot_of(r)), matrix_to_quat(r), atol=1e-15)


def test_dls_is_exact_away_from_singularities_and_bounded_at_them():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    x = rng.normal(size=6)
    sol, smin = dls(a, x, 1e-3, 1e-6)
    assert smin > 1e-6 and np.allclose(a @ sol, x)
    sing = a.copy()
    sing[:, 5] = sing[:, 4]  # rank 5
    sol, smin = dls(sing, x, 1e-2, 1e-1)
    assert smin < 1e-12 and np.all(np.isfinite(sol)) and np.linalg.norm(sol) < 1e3
