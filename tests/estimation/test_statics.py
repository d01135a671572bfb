"""The estimate (eqs. 16/17), forward statics, the eq. (22) bound and the index (eq. 23)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.estimation import RobotModel

from .helpers import TABLE_III_DEG, psi_from_bends, random_psi, robot

# tip loads of the size the method is used for: up to 0.5 N and 20 mN m, at least 10 mN
wrench_strategy = (
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6)
    .map(lambda w: np.array(w) * np.array([0.5, 0.5, 0.5, 0.02, 0.02, 0.02]))
    .filter(lambda w: np.linalg.norm(w[:3]) + np.linalg.norm(w[3:]) / 0.025 > 0.01)
)


def rel(a, b):
    return np.linalg.norm(np.asarray(a) - b) / max(np.linalg.norm(b), 1e-300)


@given(st.integers(0, 2**32 - 1), wrench_strategy, st.booleans())
def test_round_trip_n3(seed, wrench, corrected):
    rng = np.random.default_rng(seed)
    model = RobotModel.reference(corrected=corrected)
    psi = random_psi(rng, 3, 15 if corrected else 5, 85)
    tau = model.backbone_forces(psi, wrench)
    res = model.estimate_wrench(psi, tau)
    assert res.valid == (res.condition <= model.max_condition)
    if res.valid:
        assert rel(res.wrench, wrench) < 1e-9


@given(
    st.integers(0, 2**32 - 1), wrench_strategy, st.lists(st.floats(-20, 20), min_size=3, max_size=3)
)
def test_common_mode_preload_does_not_change_the_estimate(seed, wrench, preload):
    rng = np.random.default_rng(seed)
    model = RobotModel.reference()
    psi = random_psi(rng, 3)
    tau = model.backbone_forces(psi, wrench)
    loaded = model.backbone_forces(psi, wrench, preload=preload)
    np.testing.assert_allclose(loaded - tau, np.repeat(preload, 3), atol=1e-12)
    a = model.estimate_wrench(psi, tau).wrench
    b = model.estimate_wrench(psi, loaded).wrench
    assert np.linalg.norm(a - b) <= 1e-9 * (np.linalg.norm(wrench) + 1e-3)


def test_round_trip_over_many_poses_batch():
    """1e4 poses with bends 5-85 deg: all but the numerically singular ones are exact."""
    rng = np.random.default_rng(12)
    model = RobotModel.reference()
    psi = random_psi(rng, 3, 5, 85, size=10_000)
    w = rng.normal(size=(10_000, 6)) * [0.2, 0.2, 0.2, 0.005, 0.005, 0.005]
    res = model.estimate_wrench(psi, model.backbone_forces(psi, w))
    assert res.valid.mean() > 0.999
    err = np.linalg.norm(res.wrench - w, axis=-1) / np.linalg.norm(w, axis=-1)
    assert np.all(err[res.valid] < 1e-9)


def test_backbone_forces_satisfy_eq13():
    model = RobotModel.reference()
    psi = np.radians(TABLE_III_DEG[1])
    w = np.array([0.2, -0.1, 0.3, 0.004, 0.002, -0.003])
    tau = model.backbone_forces(psi, w)
    lhs = model.jacobian_q(psi).T @ tau + model.jacobian_x(psi).T @ w
    np.testing.assert_allclose(lhs, model.energy_gradient(psi), rtol=1e-11, atol=1e-14)


def test_unloaded_robot_needs_forces_to_hold_its_bend():
    model = RobotModel.reference()
    psi = np.radians(TABLE_III_DEG[0])
    tau = model.backbone_forces(psi, np.zeros(6))
    assert np.max(np.abs(tau)) > 0.1  # NiTi backbones need newtons to bend
    res = model.estimate_wrench(psi, tau)
    np.testing.assert_allclose(res.wrench, 0.0, atol=1e-12)


def test_scalar_and_batch_paths_agree():
    rng = np.random.default_rng(7)
    model = RobotModel.reference()
    psi = random_psi(rng, 3, size=64)
    tau = rng.normal(scale=2.0, size=(64, 9))
    batch = model.estimate_wrench(psi, tau)
    for i in range(64):
        one = model.estimate_wrench(psi[i], tau[i])
        assert bool(one.valid) == bool(batch.valid[i])
        np.testing.assert_allclose(one.wrench, batch.wrench[i], rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(one.condition, batch.condition[i], rtol=1e-10)
        np.testing.assert_allclose(one.sensitivity, batch.sensitivity[i], rtol=1e-10, atol=1e-14)


def test_fast_assembly_matches_matrix_form_reference():
    """The structure-of-arrays hot path equals the matrix-form eqs. (8), (10), (14)."""
    from continuum_wrench.estimation import _fast

    rng = np.random.default_rng(11)
    for corrected in (False, True):
        model = RobotModel.reference(corrected=corrected)
        psi = random_psi(rng, 3, 0, 90, size=40)
        psi[0, 0] = np.pi / 2
        psi[1, 2] = np.pi / 2 - 3e-3  # series branch
        tau = rng.normal(size=(40, 9))
        a, rhs, njqt = model.estimation_system(psi, tau)
        a2, rhs2, src = _fast.assemble_batch(model._fast_consts, psi, tau)
        np.testing.assert_allclose(a2, a, atol=1e-15)
        np.testing.assert_allclose(rhs2, rhs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(_fast.nq_batch(model._fast_consts, src), njqt, atol=1e-18)


def test_replay_determinism_same_inputs_same_bits():
    model = RobotModel.reference()
    psi = np.radians(TABLE_III_DEG[2])
    tau = np.linspace(-1, 2, 9)
    a = model.estimate_wrench(psi, tau).wrench
    b = model.estimate_wrench(psi.copy(), tau.copy()).wrench
    assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize("bend_deg", [0.0, 1e-8, 1e-6, 1e-4])
def test_straight_segment_falls_back_to_eq16(bend_deg):
    model = RobotModel.reference()
    psi = psi_from_bends([30.0, bend_deg, 60.0], [10.0, 20.0, 30.0])
    w = np.array([0.1, 0.2, -0.1, 0.001, 0.002, 0.0])
    tau = model.backbone_forces(psi, w)
    res = model.estimate_wrench(psi, tau)
    assert not res.valid
    assert res.condition > model.max_condition
    assert np.all(np.isfinite(res.wrench))
    assert np.all(np.isfinite(res.condition))
    assert np.all(np.isfinite(res.sensitivity))
    batch = model.estimate_wrench(psi[None], tau[None])
    assert not batch.valid[0] and np.all(np.isfinite(batch.wrench))


def test_all_straight_is_finite_with_prior():
    model = RobotModel.reference()
    psi = psi_from_bends([0, 0, 0], [0, 0, 0])
    prior = np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    res = model.estimate_wrench(psi, np.zeros(9), prior=prior)
    assert not res.valid
    assert np.all(np.isfinite(res.wrench))


@pytest.mark.parametrize("n", [1, 2])
def test_fewer_than_three_segments_use_eq16_with_the_prior(n):
    rng = np.random.default_rng(n)
    model = robot(n)
    psi = random_psi(rng, n, 20, 80)
    w = np.array([0.1, -0.2, 0.05, 0.001, 0.003, -0.002])
    tau = model.backbone_forces(psi, w)
    res = model.estimate_wrench(psi, tau)
    assert not res.valid
    assert np.all(np.isfinite(res.wrench))
    # the observable part is reproduced: J_nx^T W_s = J_nx^T W
    jxt = model.jacobian_x(psi).T
    np.testing.assert_allclose(jxt @ res.wrench, jxt @ w, rtol=1e-9, atol=1e-14)
    # with the true wrench as prior, eq. (16) returns it exactly
    exact = model.estimate_wrench(psi, tau, prior=w)
    np.testing.assert_allclose(exact.wrench, w, rtol=1e-9, atol=1e-12)
    # the prior only fills the null space: another prior changes only unobservable parts
    other = model.estimate_wrench(psi, tau, prior=np.ones(6))
    np.testing.assert_allclose(jxt @ other.wrench, jxt @ w, rtol=1e-9, atol=1e-14)


def test_four_segments_overdetermined_round_trip():
    rng = np.random.default_rng(4)
    model = robot(4)
    psi = random_psi(rng, 4, 20, 70)
    w = np.array([0.1, -0.2, 0.05, 0.001, 0.003, -0.002])
    res = model.estimate_wrench(psi, model.backbone_forces(psi, w))
    assert res.valid
    assert rel(res.wrench, w) < 1e-9


def test_gravity_model_round_trip():
    model = robot(3, mass=0.02)
    psi = np.radians(TABLE_III_DEG[0])
    w = np.array([0.1, -0.2, 0.05, 0.001, 0.003, -0.002])
    res = model.estimate_wrench(psi, model.backbone_forces(psi, w))
    assert rel(res.wrench, w) < 1e-9
    # gravity changes the forces that hold the same wrench
    assert not np.allclose(model.backbone_forces(psi, w), robot(3).backbone_forces(psi, w))


@given(st.integers(0, 2**32 - 1))
def test_eq22_bound_holds(seed):
    rng = np.random.default_rng(seed)
    model = RobotModel.reference()
    psi = random_psi(rng, 3, 10, 80)
    tau = rng.normal(size=9)
    e = 0.01
    res = model.estimate_wrench(psi, tau, tau_error_n=e)
    fb, mb = res.force_bound_n, res.moment_bound_nm
    comp = res.component_bound()
    for _ in range(20):
        d = rng.uniform(-e, e, 9)
        dw = model.estimate_wrench(psi, tau + d).wrench - res.wrench
        assert np.linalg.norm(dw[:3]) <= fb * (1 + 1e-9)
        assert np.linalg.norm(dw[3:]) <= mb * (1 + 1e-9)
        assert np.all(np.abs(dw) <= comp * (1 + 1e-9) + 1e-15)
    # the bound scales with the error
    f2, m2 = res.error_bound(2 * e)
    assert f2 == pytest.approx(2 * fb) and m2 == pytest.approx(2 * mb)


def test_sensitivity_is_derivative_of_estimate():
    model = RobotModel.reference()
    psi = np.radians(TABLE_III_DEG[1])
    tau = np.linspace(0.1, 1.0, 9)
    res = model.estimate_wrench(psi, tau)
    for i in range(9):
        d = np.zeros(9)
        d[i] = 1e-3
        fd = (model.estimate_wrench(psi, tau + d).wrench - res.wrench) / 1e-3
        np.testing.assert_allclose(fd, res.sensitivity[:, i], rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize(
    ("cfg", "chi"), list(zip(TABLE_III_DEG, [0.335, 0.359, 0.339], strict=True))
)
def test_performance_index_table_iii(cfg, chi):
    model = RobotModel.reference()
    assert float(model.performance_index(np.radians(cfg))) == pytest.approx(chi, abs=5e-4)


def test_performance_index_batch_equals_single():
    model = RobotModel.reference()
    psi = np.radians(TABLE_III_DEG)
    np.testing.assert_allclose(
        model.performance_index(psi),
        [float(model.performance_index(p)) for p in psi],
        rtol=1e-14,
    )


@pytest.mark.parametrize(("bend", "chi"), [(1.0, 0.208), (45.0, 0.215), (90.0, 0.240)])
def test_one_segment_index_depends_on_bend_not_delta(bend, chi):
    model = robot(1)
    for delta in (0.0, 33.0, 120.0, -75.0):
        psi = psi_from_bends([bend], [delta])
        assert float(model.performance_index(psi, length_unit=1e-3)) == pytest.approx(chi, abs=5e-4)


@pytest.mark.parametrize(("ratio", "chi"), [(5, 0.711), (10, 0.358), (25, 0.143), (50, 0.072)])
def test_one_segment_index_falls_as_l_over_r_grows(ratio, chi):
    model = RobotModel.from_dict(
        {
            "robot": {"pitch_radius_m": 3e-3},
            "segment": [
                {
                    "length_m": ratio * 3e-3,
                    "outer_diameter_m": 0.889e-3,
                    "inner_diameter_m": 0.762e-3,
                    "youngs_modulus_pa": 62e9,
                }
            ],
        }
    )
    psi = psi_from_bends([45.0], [0.0])
    assert float(model.performance_index(psi, length_unit=1e-3)) == pytest.approx(chi, abs=5e-4)


def test_index_proportional_to_r():
    base = {
        "length_m": 0.05,
        "outer_diameter_m": 0.889e-3,
        "inner_diameter_m": 0.762e-3,
        "youngs_modulus_pa": 62e9,
    }
    psi = psi_from_bends([45.0], [0.0])
    chis = [
        float(
            RobotModel.from_dict(
                {"robot": {"pitch_radius_m": r}, "segment": [base]}
            ).performance_index(psi, 1e-3)
        )
        for r in (1.5e-3, 3e-3, 6e-3)
    ]
    # chi grows with r (MODEL.md: chi proportional to r for fixed L)
    assert chis[0] < chis[1] < chis[2]


def test_index_details_parts():
    model = RobotModel.reference()
    d = model.index_details(np.radians(TABLE_III_DEG[0]))
    assert d["chi"] == pytest.approx(np.hypot(d["force_norm"], d["moment_norm"]))
    assert d["condition"] > 1.0


def test_smooth_corrected_model_takes_its_own_joint_map():
    """Review regression: the fast path must not apply the dead-band map to a smooth model."""
    from dataclasses import replace

    model = replace(RobotModel.reference(corrected=True), correction_shape="smooth")
    psi = np.radians(TABLE_III_DEG[0])
    tau = np.linspace(-1.0, 1.0, 9)
    a, rhs, _ = model.estimation_system(psi[None], tau[None])
    res = model.estimate_wrench(psi, tau)
    ref = np.linalg.solve(np.swapaxes(a, -1, -2)[0], rhs[0])
    ref[:3] /= model.length_scale_m
    np.testing.assert_allclose(res.wrench, ref, rtol=1e-10)
    np.testing.assert_allclose(model.estimate_wrench_batch(psi, tau).wrench[0], ref, rtol=1e-10)


def test_rank_deficient_systems_are_never_valid():
    """Review regression: an exactly singular J_nx^T reports the capped condition."""
    four = robot(4)
    straight = np.array([np.pi / 2, 0.0] * 4)
    res = four.estimate_wrench(straight, np.zeros(12))
    assert not res.valid and res.condition >= 1e15
    model = RobotModel.reference()
    d = model.index_details(np.array([np.pi / 2, 0.0] * 3))
    assert d["condition"] >= 1e15
    psi = random_psi(np.random.default_rng(2), 3, size=4)
    psi[1] = [np.pi / 2, 0.0] * 3  # one exactly straight robot in a batch
    batch = model.estimate_wrench(psi, np.zeros((4, 9)))
    assert list(batch.valid) == [True, False, True, True]
    assert batch.condition[1] >= 1e15 and np.all(np.isfinite(batch.wrench))


def test_opposite_infinities_are_typed_errors():
    from continuum_wrench.errors import NonFiniteError, OutOfRangeError

    model = RobotModel.reference()
    psi = np.radians(TABLE_III_DEG[0])
    with pytest.raises(NonFiniteError):
        model.estimate_wrench(psi, np.array([np.inf, -np.inf] + [0.0] * 7))
    with pytest.raises(NonFiniteError):
        model.estimate_wrench(psi, np.zeros(9), tau_error_n=float("nan"))
    with pytest.raises(OutOfRangeError, match="tau_error_n"):
        model.estimate_wrench(psi, np.zeros(9), tau_error_n=-1.0)
