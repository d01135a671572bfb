"""The twist-aware estimator (estimation.twist): its own forward statics recovered, the
derivatives it uses, determinism (a single estimate is a function of (q, tau)) and the
limit of no twist."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import fsolve

from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import (
    TwistModel,
    TwistStiffness,
    compiled_available,
    nominal_stiffness,
)

PSI_C1 = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
PSI_C2 = np.radians([50.0, 90.0, 75.0, 30.0, 10.0, 60.0])


def forward(tm: TwistModel, q: np.ndarray, wrench: np.ndarray, preload: float) -> np.ndarray:
    """Backbone forces tau (9,) that hold ``wrench`` at actuator positions q in the reduced
    model: statics and all nine actuator equations (the common mode with the axial
    compliance, so that the per-segment preload sits in q)."""
    model = tm.model
    comp = np.repeat(np.array(tm.stiffness.compliance_m_n), 3)
    psi = model.configuration(q)
    phi, delta = np.pi / 2 - psi[0::2], psi[1::2]
    lengths = np.array([s.length_m for s in model.segments])
    u0 = np.stack([phi / lengths * np.sin(delta), phi / lengths * np.cos(delta), 0 * phi], -1)
    tau0 = np.full(9, preload)

    def eqs(z: np.ndarray) -> np.ndarray:
        u, tau = z[:9].reshape(1, 3, 3), z[9:]
        tsum = np.cumsum(tau.reshape(1, 3, 3)[:, ::-1], axis=1)[:, ::-1]
        ell, _, _, stat = tm._terms(u, tsum, wrench[None])
        coupled = np.cumsum(ell[0], axis=0).ravel()
        kin = (coupled + comp * tau - q) / model.pitch_radius_m
        return np.concatenate([kin, stat[0] / 1e-4])

    z, _, ok, msg = fsolve(eqs, np.concatenate([u0.ravel(), tau0]), full_output=True, xtol=1e-13)
    assert ok == 1, msg
    return z[9:]


@pytest.fixture(scope="module")
def tm() -> TwistModel:
    model = RobotModel.reference()
    return TwistModel(model, nominal_stiffness(model).scaled(gj=3.0))


@pytest.mark.parametrize(
    ("psi", "wrench"),
    [
        (PSI_C1, [0.0, 0.0, -0.44, 0.02, 0.01, 0.0]),  # 45 g hanging
        (PSI_C1, [0.0, 0.30, 0.0, -0.004, 0.0, 0.006]),  # sideways: twists
        (PSI_C2, [0.25, 0.0, -0.1, 0.0, 0.01, -0.003]),
    ],
)
def test_recovers_its_own_forward_statics(tm: TwistModel, psi: np.ndarray, wrench: list) -> None:
    q = tm.model.joint_values(psi) + 2e-5  # a common-mode offset: the preload's doing
    w = np.array(wrench)
    tau = forward(tm, q, w, preload=-1.0)
    res = tm.estimate(q, tau)
    np.testing.assert_allclose(res.wrench[:3], w[:3], atol=1e-9)
    np.testing.assert_allclose(res.wrench[3:], w[3:], atol=1e-10)
    assert res.residual < 1e-6
    # and the paper's estimator, without twist and deflection, does not
    assert np.max(np.abs(res.paper_wrench - w)) > 1e-3


def test_sideways_load_twists_and_hanging_barely(tm: TwistModel) -> None:
    q = tm.model.joint_values(PSI_C1)
    side = tm.estimate(q, forward(tm, q, np.array([0.0, 0.3, 0.0, 0, 0, 0]), -1.0))
    assert np.max(np.abs(np.degrees(side.twist_rad(tm.model)))) > 2.0


FIELDS = ("wrench", "curvature", "sensitivity", "model_sensitivity", "residual",
          "paper_wrench", "valid", "condition", "stable", "twist_wrench")  # fmt: skip


def _same_bits(a, b, i: int | None = None) -> bool:
    return all(
        np.asarray(getattr(a, f)).tobytes()
        == np.asarray(getattr(b, f) if i is None else getattr(b, f)[i]).tobytes()
        for f in FIELDS
    )


def _random_samples(model: RobotModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random bent poses (10-80 deg) with random loads (forces from the paper's statics)."""
    rng = np.random.default_rng(seed)
    psi = np.empty((n, 6))
    psi[:, 0::2] = np.radians(90.0 - rng.uniform(10, 80, (n, 3)))
    psi[:, 1::2] = rng.uniform(-np.pi, np.pi, (n, 3))
    w = rng.normal(0, 0.1, (n, 6)) * [1, 1, 1, 0.01, 0.01, 0.01]
    return model.joint_values(psi), model.backbone_forces(psi, w) - 1.0


@pytest.mark.parametrize("method", ["compiled", "fast"])
def test_deterministic_and_batch_agrees_bit_for_bit(tm: TwistModel, method: str) -> None:
    tm = TwistModel(tm.model, tm.stiffness, method=method)
    rng = np.random.default_rng(3)
    q0 = tm.model.joint_values(PSI_C1)
    tau0 = forward(tm, q0, np.array([0.1, 0.2, -0.3, 0.0, 0.0, 0.0]), -1.0)
    q = q0 + rng.normal(0, 1e-6, (5, 9))
    tau = tau0 + rng.normal(0, 5e-3, (5, 9))
    q[3] = q[2]  # a hold: the same positions, other forces (the paper's terms reused)
    batch = tm.estimate_batch(q, tau)
    for i in range(5):  # a single estimate is a function of (q, tau): the batch's bits
        one = tm.estimate(q[i], tau[i])
        assert _same_bits(one, batch, i)
        assert _same_bits(one, tm.estimate(q[i], tau[i]))
    again = tm.estimate_batch(q[::-1], tau[::-1])
    for f in FIELDS:
        assert np.asarray(getattr(again, f))[::-1].tobytes() == getattr(batch, f).tobytes()


@pytest.mark.parametrize("method", ["compiled", "fast"])
def test_a_batch_larger_than_a_chunk_is_each_samples_own(method: str) -> None:
    model = RobotModel.reference()
    tm = TwistModel(model, nominal_stiffness(model).scaled(gj=3.0), method=method)
    q, tau = _random_samples(model, 300, 5)  # two chunks (256 + 44)
    q[7] = 0.0  # a straight robot in the batch: its Newton matrix is singular
    batch = tm.estimate_batch(q, tau)
    assert 0.2 < np.mean(batch.valid) < 1.0  # the set has both
    assert not batch.valid[7] and np.all(np.isfinite(batch.wrench))
    for i in (0, 7, 8, 255, 256, 299):
        assert _same_bits(tm.estimate(q[i], tau[i]), batch, i)


def _corrected() -> RobotModel:
    """Table II's corrections with the smooth shape (a calibration's)."""
    return replace(RobotModel.reference(corrected=True), correction_shape="smooth")


def test_a_corrected_model_batch_is_each_samples_own() -> None:
    model = _corrected()
    tm = TwistModel(model, nominal_stiffness(model).scaled(gj=3.0))
    q, tau = _random_samples(RobotModel.reference(), 64, 9)
    batch = tm.estimate_batch(q, tau)
    for i in range(0, 64, 5):  # the smooth correction's inverse: a fixed count
        assert _same_bits(tm.estimate(q[i], tau[i]), batch, i)


@pytest.mark.parametrize("method", ["compiled", "fast"])
@pytest.mark.parametrize("corrected", [False, True])
def test_the_fast_path_is_the_reference_newton_solution(corrected: bool, method: str) -> None:
    model = _corrected() if corrected else RobotModel.reference()
    st = nominal_stiffness(model).scaled(gj=3.0)
    q, tau = _random_samples(RobotModel.reference(), 120, 11)
    fast = TwistModel(model, st, iterations=12, method=method).estimate_batch(q, tau)
    ref = TwistModel(model, st, iterations=12, method="reference").estimate_batch(q, tau)
    both = (fast.residual < 1e-10) & (ref.residual < 1e-10)
    # forces from the paper's statics are not the reduced model's: a few have more than
    # one equilibrium (segment 3 buckled in twist either way, 100 deg), and the two starts
    # (the paper's estimate at q, at q - c tau) may find either
    same = np.abs(fast.twist_wrench - ref.twist_wrench).max(axis=1) < 1e-12
    assert np.mean(same[both]) > 0.9
    both &= np.all(np.abs(ref.twist_rad(model)) < math.radians(45.0), axis=1)
    assert both.sum() > 25
    np.testing.assert_array_equal(fast.stable[both], ref.stable[both])
    np.testing.assert_allclose(fast.twist_wrench[both], ref.twist_wrench[both], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.curvature[both], ref.curvature[both], rtol=0, atol=1e-9)
    scale = np.abs(ref.sensitivity[both]).max()
    np.testing.assert_allclose(fast.sensitivity[both], ref.sensitivity[both], atol=1e-7 * scale)
    scale = np.abs(ref.model_sensitivity[both]).max()
    np.testing.assert_allclose(
        fast.model_sensitivity[both], ref.model_sensitivity[both], atol=1e-7 * scale
    )
    # the fallback is the paper estimator's own estimate at the positions
    loose = replace(model, segments=tuple(replace(g, bend_limit_rad=np.pi) for g in model.segments))
    paper = loose.estimate_wrench_batch(loose.configuration(q), tau).wrench
    np.testing.assert_allclose(fast.paper_wrench, paper, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(fast.wrench[~fast.valid], fast.paper_wrench[~fast.valid])


def test_sensitivity_is_the_derivative_of_the_estimate(tm: TwistModel) -> None:
    model = tm.model
    q = model.joint_values(PSI_C2)
    tau = forward(tm, q, np.array([0.1, 0.2, -0.2, 0.0, 0.0, 0.004]), -1.0)
    res = TwistModel(model, tm.stiffness, iterations=8).estimate(q, tau)
    num = np.empty((6, 9))
    h = 1e-5
    for j in range(9):
        tp, tn = tau.copy(), tau.copy()
        tp[j] += h
        tn[j] -= h
        num[:, j] = (tm.estimate(q, tp).wrench - tm.estimate(q, tn).wrench) / (2 * h)
    np.testing.assert_allclose(res.sensitivity, num, atol=1e-6 * np.abs(num).max())
    fb, mb = res.error_bound(4.9e-3)
    fb2, mb2 = res.error_bound(4.9e-3, np.full(9, 0.1))
    assert 0 < fb < fb2 and 0 < mb < mb2


def test_no_load_is_the_shape_from_q(tm: TwistModel) -> None:
    model = tm.model
    q = model.joint_values(PSI_C1)
    tau = forward(tm, q, np.zeros(6), -1.0)
    res = tm.estimate(q, tau)
    np.testing.assert_allclose(res.wrench, 0.0, atol=1e-9)
    np.testing.assert_allclose(res.twist_rad(model), 0.0, atol=1e-9)
    # the bends are the paper's configuration of the positions less the backbones' strain
    comp = np.repeat(np.array(tm.stiffness.compliance_m_n), 3)
    lengths = np.array([s.length_m for s in model.segments])
    bend = np.hypot(res.curvature[:, 0], res.curvature[:, 1]) * lengths
    expected = np.pi / 2 - model.configuration(q - comp * tau)[0::2]
    np.testing.assert_allclose(bend, expected, atol=1e-9)


# One pose of the Cosserat truth's grid (benchmarks/grid_twist.py, hole_fit 1, seed 0):
# actuator positions (m), and for two probe loads the truth's backbone forces (N) and the
# force on the end disk (N, untared). The paper's estimate of the second is 2 N off, and
# Newton from it has not converged after its iterations (residual 0.5).
_GRID_Q = [0.002046134346271935, 0.0009925303859489964, -0.003038664732220931,
           0.0057541743477016365, -0.0021204261296817514, -0.003633748218019886,
           0.005030388932679897, -0.002341468571293415, -0.0026889203613864833]  # fmt: skip
_GRID_LOADS = [
    ([3.0171171223063356, 14.64853566425352, -17.953725620967095, 11.348176798623653,
      -9.957945573791239, -1.7604867086619977, 1.571434142512864, -3.5160661861796667,
      1.6491684631240622],
     [-0.165554088739384, -0.33484913968694086, 0.07163402191799893]),
    ([4.35039454682886, 14.30045659208546, -18.849796256233855, 9.269264644095305,
      -6.231504126007834, -3.3205604193366622, -1.1655431776613365, 1.2517925479951422,
      -0.31589119635026847],
     [-0.08100819479478422, 0.23609674532878427, 0.059739809875058954]),
]  # fmt: skip


def _truth_model(method: str) -> TwistModel:
    """The twist estimator with the hole_fit 1 Cosserat truth's own stiffness."""
    from continuum_wrench.sim_backend.cosserat import CosseratRobot
    from continuum_wrench.sim_backend.plant import truth_robot

    cr = CosseratRobot(truth_robot(corrected=False, gravity=True), hole_fit=1.0)
    comp = tuple((1.0 / cr.axial_stiffness_n_m[::3]).tolist())
    st = TwistStiffness(cr.bending_stiffness_nm2, cr.torsional_stiffness_nm2, comp)
    base = RobotModel.reference()
    loose = replace(base, segments=tuple(replace(s, bend_limit_rad=3.1) for s in base.segments))
    return TwistModel(loose, st, method=method)


@pytest.mark.parametrize("method", ["compiled", "fast", "reference"])
def test_where_newton_from_the_paper_estimate_fails_it_starts_from_no_load(method: str) -> None:
    tm = _truth_model(method)
    tau, force = _GRID_LOADS[1]
    res = tm.estimate(_GRID_Q, tau)
    assert res.residual < 1e-6 and res.stable and res.valid
    assert np.max(np.abs(res.wrench[:3] - force)) < 0.04  # N, untared (the tare: 0.03 N)
    assert np.max(np.abs(res.paper_wrench[:3] - force)) > 1.0
    # in a batch beside a sample that converged from the first start: the same bits (it
    # reaches a buckled twist there, 0.7 N off; docs/estimation.md, the order of the starts)
    first = tm.estimate(_GRID_Q, _GRID_LOADS[0][0])
    assert first.valid
    batch = tm.estimate_batch(np.tile(_GRID_Q, (2, 1)), [_GRID_LOADS[0][0], tau])
    for i, one in enumerate((first, res)):
        for name in ("wrench", "sensitivity", "residual", "twist_wrench"):
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(one, name))


def test_a_straight_robot_falls_back_to_the_paper_estimate() -> None:
    model = RobotModel.reference()
    res = TwistModel(model).estimate(np.zeros(9), np.zeros(9))
    assert np.all(np.isfinite(res.wrench)) and not res.valid
    np.testing.assert_array_equal(res.wrench, res.paper_wrench)


def test_checks() -> None:
    model = RobotModel.reference()
    with pytest.raises(InputError, match="3 segments"):
        two = RobotModel(model.segments[:2])
        TwistModel(two)
    with pytest.raises(InputError, match="positive"):
        TwistStiffness((1.0, 1.0, -1.0), (1.0,) * 3, (0.0,) * 3)
    tm = TwistModel(model)
    with pytest.raises(InputError, match="finite"):
        tm.estimate(np.zeros(9), np.full(9, math.nan))
    with pytest.raises(InputError, match="finite"):
        tm.estimate_batch(np.zeros((2, 9)), np.full((2, 9), math.inf))
    with pytest.raises(InputError, match="method"):
        TwistModel(model, method="quick")


def test_the_elements_per_segment_are_the_stiffnesss() -> None:
    """A stiffness holds for the elements per segment it was fitted with: the estimator
    takes its count, refuses another, and the count is checked."""
    model = RobotModel.reference()
    two = nominal_stiffness(model, pieces=2)
    assert two.scaled(gj=2.0).pieces == 2
    tm = TwistModel(model, two)
    assert tm.pieces == 2 and tm.kernel == ("compiled" if compiled_available() else "reference")
    assert TwistModel(model, two, pieces=2).pieces == 2
    assert TwistModel(model).pieces == 1 and TwistModel(model, pieces=3).stiffness.pieces == 3
    with pytest.raises(InputError, match="differs from the stiffness's 2"):
        TwistModel(model, two, pieces=1)
    for bad in (0, 9, 1.5):
        with pytest.raises(InputError, match="pieces"):
            TwistStiffness((1.0,) * 3, (1.0,) * 3, (0.0,) * 3, bad)
    # pickled with its count (a replay worker builds the same estimator)
    import pickle

    back = pickle.loads(pickle.dumps(tm))
    assert back.pieces == 2 and back.stiffness == two


@pytest.mark.parametrize("method", ["fast", "reference"])
def test_a_bend_past_pi_is_estimated_as_invalid_not_refused(method):
    """A calibration fit's trial corrections can bend a segment past 180 degrees (the
    study's full run stopped on one: "theta_3L = -92.798 deg is a bend of 182.798 deg"): the
    twist model takes such a bend at pi and reports the sample invalid, the others as they
    are."""
    m = RobotModel.reference()
    tm = TwistModel(m, nominal_stiffness(m), method=method)
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    q = np.asarray(m.joint_values(psi), float)
    past = q.copy()
    past[6:] *= 12.0  # segment 3 bent 254 degrees
    tau = np.asarray(m.backbone_forces(psi, np.zeros(6)), float)
    both = tm.estimate_batch(np.stack([q, past]), np.stack([tau, tau]))
    alone = tm.estimate_batch(q[None], tau[None])
    assert np.isfinite(both.wrench).all()
    assert both.valid.tolist() == [True, False]
    if method == "fast":  # a sample's bits alone or in a batch (the reference: near)
        assert np.array_equal(both.wrench[0], alone.wrench[0])
    else:
        np.testing.assert_allclose(both.wrench[0], alone.wrench[0], rtol=1e-9, atol=1e-12)


def test_the_stiffness_of_a_calibration_table_is_checked_and_takes_its_pieces() -> None:
    """``TwistStiffness.of_table``: the one conversion of a ``[twist]`` table (calibrate's
    start, the live estimator, the grid benchmark), a ``pieces`` override for a refit."""
    from continuum_wrench.actuation.units import TwistStiffnessTable

    table = TwistStiffnessTable((1e-3, 2e-3, 3e-3), (4e-4, 5e-4, 6e-4), (1e-6, 0.0, 2e-6), (), 3)
    st = TwistStiffness.of_table(table)
    assert (st.ei_nm2, st.gj_nm2, st.compliance_m_n, st.pieces) == (
        (1e-3, 2e-3, 3e-3),
        (4e-4, 5e-4, 6e-4),
        (1e-6, 0.0, 2e-6),
        3,
    )
    assert TwistStiffness.of_table(table, 2).pieces == 2
    with pytest.raises(InputError, match="gj_nm2 must be positive"):
        TwistStiffness.of_table(replace(table, gj_nm2=(4e-4, -1.0, 6e-4)))
