"""Analytical checks of the kinematics: closed forms and finite differences (eqs. 2-10)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.estimation import RobotModel

from .helpers import TABLE_III_DEG, psi_from_bends, random_psi, robot

H = 1e-6


def fd_jacobian_x(model: RobotModel, psi: np.ndarray, h: float = H) -> np.ndarray:
    """Central differences of tip_pose: linear part from P_n, angular from R_n."""
    m = psi.shape[-1]
    out = np.zeros((6, m))
    for j in range(m):
        dp = np.zeros(m)
        dp[j] = h
        r_p, p_p = model.tip_pose(psi + dp)
        r_m, p_m = model.tip_pose(psi - dp)
        out[:3, j] = (p_p - p_m) / (2 * h)
        dr = (r_p - r_m) / (2 * h)
        r0, _ = model.tip_pose(psi)
        w = dr @ r0.T  # skew(omega)
        out[3:, j] = [w[2, 1], w[0, 2], w[1, 0]]
    return out


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def test_single_segment_closed_form_position_and_rotation():
    model = robot(1)
    bend, delta = np.radians(40.0), np.radians(25.0)
    rot, pos = model.tip_pose([np.pi / 2 - bend, delta])
    L = 0.05
    expected = (L / bend) * np.array(
        [np.cos(delta) * (1 - np.cos(bend)), -np.sin(delta) * (1 - np.cos(bend)), np.sin(bend)]
    )
    np.testing.assert_allclose(pos, expected, rtol=1e-14, atol=1e-16)
    # the end-disk z axis is the backbone tangent, bending toward (cos d, -sin d, 0)
    np.testing.assert_allclose(
        rot[:, 2],
        [np.cos(delta) * np.sin(bend), -np.sin(delta) * np.sin(bend), np.cos(bend)],
        atol=1e-15,
    )
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(rot) == pytest.approx(1.0)


def test_straight_robot_is_a_line_along_z():
    model = RobotModel.reference()
    rot, pos = model.tip_pose(psi_from_bends([0, 0, 0], [10, 70, -40]))
    np.testing.assert_allclose(pos, [0, 0, 0.12], atol=1e-16)
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-15)


@pytest.mark.parametrize("cfg", TABLE_III_DEG)
def test_jacobian_x_equals_finite_differences_table_iii(cfg):
    model = RobotModel.reference()
    psi = np.radians(cfg)
    assert rel_err(model.jacobian_x(psi), fd_jacobian_x(model, psi)) < 1e-8


@given(st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_jacobian_x_equals_finite_differences_random(n, seed):
    rng = np.random.default_rng(seed)
    model = robot(n)
    psi = random_psi(rng, n, 0.5, 89)
    assert rel_err(model.jacobian_x(psi), fd_jacobian_x(model, psi)) < 1e-8


@pytest.mark.parametrize("offset", [0.0, 1e-9, 1e-7, 1e-6, -1e-6])
def test_jacobian_x_near_straight(offset):
    """Within 1e-6 rad of straight the series branch must agree with differences."""
    model = RobotModel.reference()
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    psi[2] = np.pi / 2 - offset  # segment 2 (almost) straight
    fd = fd_jacobian_x(model, psi, h=1e-7)
    assert rel_err(model.jacobian_x(psi), fd) < 1e-8


def test_jacobian_x_columns_match_model_md_single_segment():
    """J_v, J_w of MODEL.md for one segment with the a, b, c quotients."""
    model = robot(1)
    th, d = np.radians(55.0), np.radians(-70.0)
    eps = th - np.pi / 2
    a = (1 - np.cos(eps) - eps * np.sin(eps)) / eps**2
    b = (np.cos(eps) - 1) / eps
    c = (eps * np.cos(eps) - np.sin(eps)) / eps**2
    L = 0.05
    jv = L * np.array([[np.cos(d) * a, -np.sin(d) * b], [-np.sin(d) * a, -np.cos(d) * b], [c, 0]])
    jw = np.array(
        [
            [-np.sin(d), np.cos(d) * np.cos(th)],
            [-np.cos(d), -np.sin(d) * np.cos(th)],
            [0, np.sin(th) - 1],
        ]
    )
    np.testing.assert_allclose(model.jacobian_x([th, d]), np.vstack([jv, jw]), atol=1e-15)


def test_straight_is_singular_delta_column_vanishes():
    model = robot(1)
    jx = model.jacobian_x([np.pi / 2, 0.3])
    jq = model.jacobian_q([np.pi / 2, 0.3])
    assert np.allclose(jx[:, 1], 0.0, atol=1e-15)
    assert np.allclose(jq[:, 1], 0.0, atol=1e-18)


def test_joint_values_eq2_single_segment():
    model = robot(1)
    th, d = np.radians(35.0), np.radians(12.0)
    q = model.joint_values([th, d])
    di = d + np.arange(3) * 2 * np.pi / 3
    np.testing.assert_allclose(q, 3e-3 * np.cos(di) * (th - np.pi / 2), rtol=1e-14)
    assert q.sum() == pytest.approx(0.0, abs=1e-18)


def test_joint_values_coupling_eq10():
    """Segment t's actuators move with every proximal segment's bend."""
    model = RobotModel.reference()
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    q = model.joint_values(psi).reshape(3, 3)
    local = [robot(1).joint_values(psi[2 * t : 2 * t + 2]) for t in range(3)]
    np.testing.assert_allclose(q[0], local[0], rtol=1e-14)
    np.testing.assert_allclose(q[1], local[0] + local[1], rtol=1e-14)
    np.testing.assert_allclose(q[2], local[0] + local[1] + local[2], rtol=1e-14)


@given(st.integers(1, 4), st.integers(0, 2**32 - 1), st.booleans())
def test_jacobian_q_equals_finite_differences(n, seed, corrected):
    rng = np.random.default_rng(seed)
    model = robot(n, corrected=corrected)
    psi = random_psi(rng, n, 20, 89)  # away from the corrected dead band
    jq = model.jacobian_q(psi)
    fd = np.zeros_like(jq)
    for j in range(2 * n):
        dp = np.zeros(2 * n)
        dp[j] = H
        fd[:, j] = (model.joint_values(psi + dp) - model.joint_values(psi - dp)) / (2 * H)
    assert rel_err(jq, fd) < 1e-7


@given(st.integers(1, 4), st.integers(0, 2**32 - 1), st.booleans())
def test_configuration_inverts_joint_values(n, seed, corrected):
    rng = np.random.default_rng(seed)
    model = robot(n, corrected=corrected)
    psi = random_psi(rng, n, 15, 89)
    back = model.configuration(model.joint_values(psi))
    np.testing.assert_allclose(back[0::2], psi[0::2], atol=1e-10)
    np.testing.assert_allclose(np.cos(back[1::2] - psi[1::2]), 1.0, atol=1e-12)


def test_configuration_ignores_common_mode_and_handles_straight():
    model = RobotModel.reference()
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    q = model.joint_values(psi) + np.repeat([1e-4, -2e-4, 3e-5], 3)
    np.testing.assert_allclose(model.configuration(q), psi, atol=1e-10)
    straight = model.configuration(np.zeros(9))
    np.testing.assert_allclose(straight, [np.pi / 2, 0] * 3)


def test_corrected_dead_band_and_reading():
    """Eq. 25 as read in MODEL.md: r cos(delta_i)(kappa (theta - theta_0) + theta_c) when bent,
    zero inside the dead band bend < theta_c / kappa."""
    model = RobotModel.reference(corrected=True)
    seg = model.segments[0]
    th, d = np.radians(50.0), np.radians(20.0)
    di = d + np.arange(3) * 2 * np.pi / 3
    psi = np.array([th, d, np.pi / 2, 0, np.pi / 2, 0])
    q = model.joint_values(psi)[:3]
    expected = 3e-3 * np.cos(di) * (seg.kappa * (th - np.pi / 2) + seg.theta_c_rad)
    np.testing.assert_allclose(q, expected, rtol=1e-13)
    inside = np.array(
        [np.pi / 2 - 0.5 * seg.theta_c_rad / seg.kappa, d, np.pi / 2, 0, np.pi / 2, 0]
    )
    np.testing.assert_allclose(model.joint_values(inside), 0.0, atol=1e-18)


def test_backbone_curve_ends_at_the_disks():
    model = RobotModel.reference()
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    curve = model.backbone_curve(psi, points_per_segment=10)
    _, ends = model.disk_frames(psi)
    assert curve.shape == (31, 3)
    np.testing.assert_allclose(curve[0], 0.0)
    np.testing.assert_allclose(curve[10], ends[0], atol=1e-15)
    np.testing.assert_allclose(curve[30], ends[2], atol=1e-15)
    seglen = np.linalg.norm(np.diff(curve[:11], axis=0), axis=1).sum()
    assert seglen == pytest.approx(0.05, rel=1e-3)  # chords of an arc of length 50 mm


def test_batch_shapes():
    model = RobotModel.reference()
    rng = np.random.default_rng(3)
    psi = random_psi(rng, 3, size=8).reshape(2, 4, 6)
    assert model.jacobian_x(psi).shape == (2, 4, 6, 6)
    assert model.jacobian_q(psi).shape == (2, 4, 9, 6)
    rot, pos = model.tip_pose(psi)
    assert rot.shape == (2, 4, 3, 3) and pos.shape == (2, 4, 3)
    assert model.energy(psi).shape == (2, 4)
    assert model.energy_gradient(psi).shape == (2, 4, 6)
    one = model.jacobian_x(psi[1, 2])
    np.testing.assert_array_equal(model.jacobian_x(psi)[1, 2], one)


def smooth_reference() -> RobotModel:
    from dataclasses import replace

    return replace(RobotModel.reference(corrected=True), correction_shape="smooth")


@given(st.integers(0, 2**32 - 1))
def test_smooth_corrections_jacobian_and_inverse(seed):
    """The smooth correction shape: J_nq equals differences, and configuration inverts
    joint_values everywhere, straight included."""
    rng = np.random.default_rng(seed)
    model = smooth_reference()
    psi = random_psi(rng, 3, 0.0, 89.0)
    jq = model.jacobian_q(psi)
    fd = np.zeros_like(jq)
    for j in range(6):
        dp = np.zeros(6)
        dp[j] = H
        fd[:, j] = (model.joint_values(psi + dp) - model.joint_values(psi - dp)) / (2 * H)
    assert rel_err(jq, fd) < 1e-7
    back = model.configuration(model.joint_values(psi))
    np.testing.assert_allclose(back[0::2], psi[0::2], atol=1e-10)


def test_smooth_corrections_agree_with_the_dead_band_when_bent():
    dead = RobotModel.reference(corrected=True)
    smooth = smooth_reference()
    bent = psi_from_bends([60.0, 70.0, 80.0], [10.0, 20.0, 30.0])
    np.testing.assert_allclose(smooth.joint_values(bent), dead.joint_values(bent), rtol=2e-3)
    near = psi_from_bends([2.0, 1.0, 0.5], [10.0, 20.0, 30.0])
    assert np.all(np.abs(dead.joint_values(near)) == 0.0)  # inside the dead band
    assert np.all(np.abs(smooth.joint_values(near)) > 0.0)  # no dead band
    assert np.linalg.matrix_rank(smooth.jacobian_q(near)) == 6
