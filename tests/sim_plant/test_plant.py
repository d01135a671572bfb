"""The truth plant of the simulated rig: statics, loads, preload, friction, scenario files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum_wrench.constants import GRAM_FORCE_N
from continuum_wrench.errors import BadValueError, UnknownKeyError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.plant import (
    Load,
    RobotPlant,
    truth_robot,
)
from continuum_wrench.sim_backend.truth_plant import default_plant

PSI = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
EST = RobotModel.reference()


def quiet_plant(loads=(), **kw) -> RobotPlant:
    """Truth == estimator model: no corrections, no gravity, no friction."""
    robot = truth_robot(corrected=False, gravity=False)
    kw.setdefault("friction_coulomb_n", 0.0)
    kw.setdefault("friction_static_n", 0.0)
    return RobotPlant(robot, loads, update_period_s=0.0, **kw)


def test_truth_robot_mass_per_length():
    robot = truth_robot()
    seg = robot.segments
    area = [math.pi / 4 * (s.outer_diameter_m**2 - s.inner_diameter_m**2) for s in seg]
    expected_1 = 6450 * (4 * area[0] + 3 * (area[1] + area[2])) + 0.15e-3 / 5e-3
    assert seg[0].mass_per_length_kg_m == pytest.approx(expected_1)
    assert seg[2].mass_per_length_kg_m == pytest.approx(6450 * 4 * area[2] + 0.03)
    assert robot.corrected
    total_g = sum(s.mass_per_length_kg_m * s.length_m for s in seg) * 1e3
    assert 3.0 < total_g < 6.0  # a few grams of robot


def test_quiet_plant_equals_the_estimator_model():
    plant = quiet_plant()
    q = EST.joint_values(PSI)
    tau = plant.forces_n(0, q)
    np.testing.assert_allclose(tau, EST.backbone_forces(PSI, np.zeros(6)), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(plant.truth()["psi"], PSI, atol=1e-12)
    np.testing.assert_allclose(EST.estimate_wrench(PSI, tau).wrench, 0.0, atol=1e-9)


def test_hanging_weight_on_a_probe():
    load = Load("weight", start_s=1.0, mass_g=25.0, direction=(1.0, 0.0, 0.0))
    plant = quiet_plant([load])
    q = EST.joint_values(PSI)
    before = plant.forces_n(0, q)
    assert np.allclose(plant.truth()["wrench"], 0.0)
    after = plant.forces_n(int(2e9), q)
    truth = plant.truth()
    force = 25e-3 * 9.80665 * np.array([1.0, 0.0, 0.0])
    arm = 0.025 * truth["tip_rotation"][:, 2]
    np.testing.assert_allclose(truth["wrench"], np.concatenate([force, np.cross(arm, force)]))
    est = EST.estimate_wrench(PSI, after).wrench - EST.estimate_wrench(PSI, before).wrench
    np.testing.assert_allclose(est, truth["wrench"], rtol=1e-8, atol=1e-10)


def test_load_ramp_and_end():
    load = Load("wrench", start_s=1.0, end_s=3.0, ramp_s=1.0, wrench=(0.2, 0, 0, 0, 0, 0))
    assert load.scale(0.5) == 0.0
    assert load.scale(1.5) == pytest.approx(0.5)
    assert load.scale(2.5) == 1.0
    assert load.scale(3.0) == 0.0


def test_spring_contact_pushes_only_inside():
    plant = quiet_plant()
    q = EST.joint_values(PSI)
    plant.forces_n(0, q)
    rot, pos = plant.truth()["tip_rotation"], plant.truth()["tip_position_m"]
    tip = pos + 0.025 * rot[:, 2]
    normal = np.array([0.0, 0.0, -1.0])
    # the probe tip is 1 mm inside the surface of the first, 1 mm short of the second
    inside = Load(
        "spring", stiffness_n_m=200.0, point_m=tuple(tip + 1e-3 * normal), normal=tuple(normal)
    )
    outside = Load(
        "spring", stiffness_n_m=200.0, point_m=tuple(tip - 1e-3 * normal), normal=tuple(normal)
    )
    w_in = inside.wrench_on_end_disk(0.0, rot, pos)
    np.testing.assert_allclose(w_in[:3], 200.0 * 1e-3 * normal, rtol=1e-9)
    np.testing.assert_allclose(outside.wrench_on_end_disk(0.0, rot, pos), 0.0)


def test_common_mode_preload_changes_forces_not_the_estimate():
    plant = quiet_plant()
    q = EST.joint_values(PSI)
    tau0 = plant.forces_n(0, q)
    shift = np.repeat([2e-6, -1e-6, 0.5e-6], 3)
    tau1 = quiet_plant().forces_n(0, q + shift)
    delta = tau1 - tau0
    # microns of common mode are tenths of newtons: k_t = E A_t / (L_1 + .. + L_t)
    seg = EST.segments
    for t, shift_t in enumerate([2e-6, -1e-6, 0.5e-6]):
        area = math.pi / 4 * (seg[t].outer_diameter_m ** 2 - seg[t].inner_diameter_m ** 2)
        k = seg[t].youngs_modulus_pa * area / sum(s.length_m for s in seg[: t + 1])
        np.testing.assert_allclose(delta[3 * t : 3 * t + 3], k * shift_t, rtol=1e-6)
    np.testing.assert_allclose(
        EST.estimate_wrench(PSI, tau1).wrench, EST.estimate_wrench(PSI, tau0).wrench, atol=1e-9
    )


def test_friction_direction_and_stiction():
    fc, fs = 0.3 * GRAM_FORCE_N, 0.45 * GRAM_FORCE_N
    plant = quiet_plant(friction_coulomb_n=fc, friction_static_n=fs, preload_stiffness=False)
    q = EST.joint_values(PSI)
    plant.forces_n(0, q)
    step = np.zeros(9)
    step[0] = 1e-6
    up = plant.forces_n(1_000_000, q + step)
    true_up = plant.truth()["tau_true_n"]
    assert up[0] == pytest.approx(true_up[0] + fc)  # pushing reads more compression
    down = plant.forces_n(2_000_000, q)
    true_down = plant.truth()["tau_true_n"]
    assert down[0] == pytest.approx(true_down[0] - fc)
    # at rest, a small change of the true force does not move the reading (stiction)
    small = Load("wrench", start_s=0.0025, wrench=(1e-4, 0, 0, 0, 0, 0))
    plant.loads = (small,)
    held = plant.forces_n(3_000_000, q)
    assert held[0] == pytest.approx(down[0])
    # a large change slips: the reading follows to within the Coulomb friction
    plant.loads = (Load("wrench", start_s=0.0035, wrench=(0.5, 0.5, 0, 0, 0, 0)),)
    slipped = plant.forces_n(4_000_000, q)
    true_now = plant.truth()["tau_true_n"]
    moved = np.abs(true_now - held) > fs
    assert moved.sum() >= 3
    np.testing.assert_allclose(np.abs(slipped - true_now)[moved], fc, rtol=1e-9)
    np.testing.assert_array_equal(slipped[~moved], held[~moved])


def test_default_truth_differs_from_the_estimator():
    plant = default_plant()
    q = EST.joint_values(PSI)
    tau = plant.forces_n(0, q)
    truth = plant.truth()
    assert not np.allclose(truth["psi"], PSI, atol=1e-3)  # corrected kinematics
    est = EST.estimate_wrench(PSI, tau).wrench
    assert np.linalg.norm(est[:3]) > 1e-3  # gravity + model error read as a force


def test_update_period_holds_the_last_equilibrium():
    plant = RobotPlant(
        truth_robot(corrected=False, gravity=False),
        update_period_s=0.005,
        friction_coulomb_n=0.0,
        friction_static_n=0.0,
    )
    q = EST.joint_values(PSI)
    a = plant.forces_n(0, q)
    b = plant.forces_n(1_000_000, q * 1.01)  # moved, but within the update period
    np.testing.assert_array_equal(a, b)
    c = plant.forces_n(6_000_000, q * 1.01)
    assert not np.allclose(a, c)


@pytest.mark.parametrize(
    ("scenario", "error", "words"),
    [
        ({"plant": {"frictin_coulomb_n": 0.1}}, UnknownKeyError, "friction_coulomb_n"),
        ({"load": [{"kind": "anvil"}]}, BadValueError, "kind"),
        ({"load": [{"kind": "weight", "mass_kg": 1}]}, UnknownKeyError, "mass_g"),
        (
            {"load": [{"kind": "weight", "mass_g": 10, "direction": [0, 0, 0]}]},
            BadValueError,
            "non-zero",
        ),
        ({"load": [{"kind": "spring", "stiffness_n_m": -1}]}, BadValueError, "stiffness_n_m"),
        ({"load": {"kind": "weight"}}, BadValueError, "array of tables"),
    ],
)
def test_bad_scenarios_name_the_problem(scenario, error, words):
    with pytest.raises(error, match=words):
        default_plant(3, scenario)


def test_segment_count_must_match_the_board():
    with pytest.raises(BadValueError, match="segments"):
        default_plant(2, None)


@pytest.mark.parametrize("corrected, gravity", [(True, True), (False, False), (True, False)])
def test_float_statics_equal_the_models_array_path(corrected, gravity):
    """The plant's re-solve (RobotModel.positions_statics on floats) gives the model's psi
    (configuration), tip pose and eq. (13) forces (backbone_forces on arrays) plus the axial
    preload of each segment's common mode (q - joint_values(psi)), within rounding."""
    robot = truth_robot(corrected=corrected, gravity=gravity)
    weight = Load("weight", mass_g=25.0, direction=(1.0, 0.0, 0.0))
    plant = RobotPlant(robot, [weight])
    rng = np.random.default_rng(7)
    q_bent = robot.joint_values(PSI)
    axial = plant._axial_n_m
    for q in [np.zeros(9), q_bent, *(q_bent * rng.uniform(-1.5, 1.5) for _ in range(20))]:
        q = q + rng.normal(0.0, 1e-4, 9) * (q.any())
        psi, tau, rot, pos, wrench = plant._statics(q, 1.0)
        psi_ref = robot.configuration(q)
        np.testing.assert_allclose(psi, psi_ref, rtol=0.0, atol=1e-12)
        rot_ref, pos_ref = robot.tip_pose(psi_ref)
        np.testing.assert_allclose(rot, rot_ref, rtol=0.0, atol=1e-13)
        np.testing.assert_allclose(pos, pos_ref, rtol=0.0, atol=1e-15)
        np.testing.assert_allclose(wrench, plant.external_wrench(1.0, rot_ref, pos_ref), atol=1e-12)
        ref = robot.backbone_forces(psi_ref, wrench) + axial * (q - robot.joint_values(psi_ref))
        np.testing.assert_allclose(tau, ref, rtol=0.0, atol=1e-9 * np.max(np.abs(ref)) + 1e-12)
