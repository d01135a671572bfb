"""The Cosserat-rod model: arc limit, closed forms, statics consistency, typed failures."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.errors import ConvergenceError, NonFiniteError, ShapeError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.cosserat import CosseratRobot
from continuum_wrench.sim_backend.plant import Load, truth_robot

ARC = RobotModel.reference()
#: the inextensible limit: the backbones 1e4 times stiffer axially
STIFF = CosseratRobot(ARC, axial_stiffness_scale=1e4)
REAL = CosseratRobot(ARC)
ONE = replace(ARC, segments=ARC.segments[:1])
TABLE_III = np.radians(
    [[60, -45, 30, 0, 10, 150], [50, 90, 75, 30, 10, 60], [60, -150, 60, 45, 10, 60]]
)


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of a^T b, robust to the tiny non-orthogonality of an integrated frame."""
    d = a.T @ b
    skew = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2.0
    return math.degrees(math.atan2(np.linalg.norm(skew), (np.trace(d) - 1.0) / 2.0))


def psi_of(bends_deg, deltas_deg) -> np.ndarray:
    psi = np.empty(2 * len(bends_deg))
    psi[0::2] = np.pi / 2 - np.radians(bends_deg)
    psi[1::2] = np.radians(deltas_deg)
    return psi


@given(
    st.lists(st.floats(0.0, 80.0), min_size=3, max_size=3),
    st.lists(st.floats(-180.0, 180.0), min_size=3, max_size=3),
)
def test_unloaded_shape_is_the_circular_arc_model(bends, deltas):
    psi = psi_of(bends, deltas)
    eq = STIFF.solve(ARC.joint_values(psi))
    rot, pos = ARC.tip_pose(psi)
    assert np.linalg.norm(eq.tip_pos - pos) < 0.2e-3
    assert rotation_angle_deg(rot, eq.tip_rot) < 1.0
    # and every end disk, not only the tip
    rots, poss = ARC.disk_frames(psi)
    for k in range(3):
        assert np.linalg.norm(eq.disk_pos[k] - poss[k]) < 0.2e-3
        assert rotation_angle_deg(rots[k], eq.disk_rot[k]) < 1.0


def test_unloaded_agreement_is_tight_not_just_within_tolerance():
    for psi in TABLE_III:
        eq = STIFF.solve(ARC.joint_values(psi))
        _, pos = ARC.tip_pose(psi)
        assert np.linalg.norm(eq.tip_pos - pos) < 1e-6  # 1 um: compliance 1e-4 of NiTi's
        np.testing.assert_allclose(eq.equivalent_psi(), psi, atol=1e-4)


def test_unloaded_deviation_from_the_arc_is_the_axial_compliance():
    """Real NiTi backbones strain under the forces that bend the robot: the deviation from
    the arc model is first order in the axial compliance 1 / (E A)."""
    for psi in TABLE_III:
        q = ARC.joint_values(psi)
        _, pos = ARC.tip_pose(psi)
        dev = [
            np.linalg.norm(CosseratRobot(ARC, axial_stiffness_scale=s).solve(q).tip_pos - pos)
            for s in (1.0, 10.0)
        ]
        assert dev[0] > 0.2e-3  # the realistic plant is not the estimator's model
        assert dev[1] / dev[0] == pytest.approx(0.1, rel=0.2)


def test_single_segment_unloaded_forces_are_eq_13():
    """One segment has no distal backbones: the composite and the energy model agree."""
    model = CosseratRobot(ONE, axial_stiffness_scale=1e4)
    for bend, delta in [(10, 30), (45, -100), (80, 170)]:
        psi = psi_of([bend], [delta])
        eq = model.solve(ONE.joint_values(psi))
        tau = ONE.backbone_forces(psi, np.zeros(6))
        # they differ at first order in r kappa (eq. 14's secondary curvature eps / L_i)
        r_kappa = ARC.pitch_radius_m * math.radians(bend) / ONE.segments[0].length_m
        assert np.max(np.abs(eq.tau - tau)) < 0.1 * r_kappa * np.max(np.abs(tau))


@pytest.mark.parametrize("direction_deg", [0.0, 70.0, 200.0])
def test_cantilever_tip_force_is_euler_bernoulli(direction_deg):
    """Force control with slack secondaries: a straight rod of E I = 4 E I_1."""
    model = CosseratRobot(ONE)
    ei = model.bending_stiffness_nm2[0]
    assert ei == pytest.approx(4 * ONE.segments[0].bending_stiffness_nm2)
    length = ONE.segments[0].length_m
    f = 0.01 * ei / length**2  # deflection 1/300 of L: geometric nonlinearity ~1e-5
    d = np.radians(direction_deg)
    force = f * np.array([math.cos(d), math.sin(d), 0.0])
    eq = model.solve_forces(np.zeros(3), [*force, 0.0, 0.0, 0.0])
    expected = f * length**3 / (3 * ei)
    deflection = eq.tip_pos[:2] @ force[:2] / f
    assert deflection == pytest.approx(expected, rel=1e-2)
    assert np.linalg.norm(eq.tip_pos[:2]) == pytest.approx(expected, rel=1e-2)


def test_pure_tip_moment_gives_an_arc_of_curvature_m_over_ei():
    model = CosseratRobot(ONE)
    ei = model.bending_stiffness_nm2[0]
    length = ONE.segments[0].length_m
    moment = 1.2 * ei / length  # a 69 deg bend: large, still an exact circle
    eq = model.solve_forces(np.zeros(3), [0.0, 0.0, 0.0, 0.0, moment, 0.0])
    rho = ei / moment
    centre = np.array([rho, 0.0, 0.0])
    radii = np.linalg.norm(eq.shape - centre, axis=1)
    np.testing.assert_allclose(radii, rho, rtol=1e-6)
    assert rotation_angle_deg(np.eye(3), eq.tip_rot) == pytest.approx(
        math.degrees(length / rho), rel=1e-5
    )


def _probe_weight(mass_g, direction):
    load = Load("weight", mass_g=mass_g, direction=direction)
    return load, (lambda rot, pos: load.wrench_on_end_disk(0.0, rot, pos))


@pytest.mark.parametrize("k", [0, 1, 2])
def test_statics_consistency_with_load_and_gravity(k):
    """Forces fed back with the solved shape reproduce the applied wrench to tolerance."""
    model = CosseratRobot(truth_robot(corrected=False))
    _, wrench = _probe_weight(40.0, (0.3, -0.8, 0.52))
    eq = model.solve(ARC.joint_values(TABLE_III[k]), wrench)
    assert eq.residual <= model.tolerance_n
    np.testing.assert_allclose(eq.wrench, wrench(eq.tip_rot, eq.tip_pos), atol=1e-15)
    tip = model.tip_wrench_from(eq.tau, eq.base_wrench)
    length = ARC.length_scale_m
    np.testing.assert_allclose(tip[:3], eq.wrench[:3], atol=2 * model.tolerance_n)
    np.testing.assert_allclose(tip[3:], eq.wrench[3:], atol=2 * model.tolerance_n * length)
    # the same forces as actuator *forces* (force control) give the same shape back
    # (force control is soft: about 2 m/N at the tip, so the solver tolerance is ~0.2 um)
    back = model.solve_forces(eq.tau, eq.wrench)
    np.testing.assert_allclose(back.tip_pos, eq.tip_pos, atol=1e-6)
    np.testing.assert_allclose(back.base_wrench, eq.base_wrench, atol=1e-6)
    # and the backbones are as long as the actuators and their axial springs say
    stretch = eq.lengths - np.repeat(np.cumsum([s.length_m for s in ARC.segments]), 3)
    np.testing.assert_allclose(stretch, eq.q - eq.tau / model.axial_stiffness_n_m, atol=1e-12)


def test_gravity_base_reaction_is_the_weight():
    robot = truth_robot(corrected=False)
    model = CosseratRobot(robot)
    eq = model.solve(ARC.joint_values(TABLE_III[0]))
    weight = sum(s.mass_per_length_kg_m * s.length_m for s in robot.segments)
    np.testing.assert_allclose(eq.base_wrench[:3], [0.0, 0.0, -9.81 * weight], atol=1e-9)


def test_warm_start_reuses_the_jacobian():
    q = ARC.joint_values(TABLE_III[0])
    cold = REAL.solve(q)
    assert cold.jacobians >= 1
    warm = REAL.solve(q + 1e-5, guess=cold)
    assert warm.jacobians == 0
    assert warm.iterations <= 3


def test_discretisation_converges():
    q = ARC.joint_values(TABLE_III[1])
    _, wrench = _probe_weight(50.0, (1.0, 0.0, 0.0))
    coarse = CosseratRobot(ARC, steps_per_segment=10).solve(q, wrench)
    fine = CosseratRobot(ARC, steps_per_segment=40).solve(q, wrench)
    assert np.linalg.norm(coarse.tip_pos - fine.tip_pos) < 2e-6
    assert np.max(np.abs(coarse.tau - fine.tau)) < 1e-3  # 0.1 gram-force


def test_non_convergence_is_a_typed_error():
    model = CosseratRobot(ARC, max_iterations=1)
    _, wrench = _probe_weight(50.0, (1.0, 0.0, 0.0))
    with pytest.raises(ConvergenceError, match="did not converge"):
        model.solve(ARC.joint_values(TABLE_III[0]), wrench)


def test_bad_inputs_are_typed_errors():
    with pytest.raises(ShapeError, match="q"):
        REAL.solve(np.zeros(8))
    with pytest.raises(NonFiniteError, match="q"):
        REAL.solve([np.nan] * 9)
    with pytest.raises(ShapeError, match="wrench"):
        REAL.solve(np.zeros(9), [0.0, 1.0])
    with pytest.raises(ValueError, match="steps_per_segment"):
        CosseratRobot(ARC, steps_per_segment=0)
