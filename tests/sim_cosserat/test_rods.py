"""The rods truth (sim_backend/rods.py): every backbone its own Cosserat rod, tight disk holes.

Closed forms, conservativeness, the cross-check against the composite Cosserat truth at
hole_fit 1, and the plant wiring (docs/cosserat.md, "The rods truth")."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.optimize

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.errors import (
    BadValueError,
    ConvergenceError,
    InputError,
    NonFiniteError,
    ShapeError,
    UnknownKeyError,
)
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.cosserat import CosseratRobot, solve_by_continuation
from continuum_wrench.sim_backend.cosserat_plant import CosseratPlant
from continuum_wrench.sim_backend.plant import Load, loads_wrench, truth_robot
from continuum_wrench.sim_backend.rods import RodsRobot
from continuum_wrench.sim_backend.truth_plant import plant_from_scenario

TABLE_II = RobotModel.reference()
SEG3 = replace(TABLE_II, segments=TABLE_II.segments[-1:])  # segment 3 alone, gravity off
SEG1 = replace(TABLE_II, segments=TABLE_II.segments[:1])
L = SEG3.segments[0].length_m
EI = SEG3.segments[0].bending_stiffness_nm2
R_PITCH = SEG3.pitch_radius_m
C1 = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
C1[0::2] = np.pi / 2 - C1[0::2]


@pytest.fixture(scope="module")
def seg3() -> RodsRobot:
    return RodsRobot(SEG3)


def test_topology_of_the_table_ii_robot():
    rods = RodsRobot(TABLE_II)
    assert rods.n_disks == 10 + 8 + 6  # 5 mm pitch
    # 24 primary spans, secondaries through 10, 18 and 24 disks (3 each)
    spans = 24 + 3 * (10 + 18 + 24)
    assert rods.n_unknowns == 6 * 24 + 6 * spans + (spans - 24)


def test_cantilever_small_deflection_is_beam_theory(seg3):
    """Slack secondaries (force control, tau = 0): F L^3 / (3 sum E I) within 0.1 %."""
    force = 0.01
    eq = seg3.solve_forces(np.zeros(3), [force, 0, 0, 0, 0, 0])
    beam = force * L**3 / (3 * 4 * EI)
    assert eq.tip_pos[0] == pytest.approx(beam, rel=1e-3)


def test_pure_moment_gives_a_constant_curvature_arc(seg3):
    """Load cells at zero force under a tip moment M_y: every disk on one circle of radius
    R. Each backbone bends on its own concentric arc (curvature k_i = 1 / (R - a_i), a_i the
    hole's offset towards the centre) and, past the base plate, carries the configurational
    compression W_i = E I k_i^2 / 2, which stretches the primary by sum W_i / E A; so
    M = E I k + sum (E I k_i + W_i a_i) with R = (1 + sum W_i / E A) / k (the composite's
    E I / M to O((r / R)^2))."""
    moment = 4 * EI * 1.0 / L
    eq = seg3.solve_forces(np.zeros(3), [0, 0, 0, 0, moment, 0])
    a = np.array([R_PITCH * math.cos(2 * math.pi * i / 3) for i in range(3)])
    s = SEG3.segments[0]
    ea = s.youngs_modulus_pa * math.pi / 4 * (s.outer_diameter_m**2 - s.inner_diameter_m**2)

    def geometry(k: float) -> tuple[float, np.ndarray, float]:
        stretch = 1.0
        for _ in range(5):
            ki = 1.0 / (stretch / k - a)
            stretch = 1.0 + float(np.sum(0.5 * EI * ki**2)) / ea
        return stretch / k, ki, stretch

    def balance(k: float) -> float:
        _, ki, _ = geometry(k)
        return EI * k + float(np.sum(EI * ki + 0.5 * EI * ki**2 * a)) - moment

    k = scipy.optimize.brentq(balance, 0.5 / L, 2 / L, xtol=1e-14)
    radius, _, stretch = geometry(k)
    pos = seg3.span_states(eq)["disk_pos"]
    assert np.allclose(np.hypot(pos[:, 0] - radius, pos[:, 2]), radius, rtol=0, atol=5e-8)
    assert np.allclose(pos[:, 1], 0.0, atol=1e-12)
    bend = math.atan2(eq.tip_rot[0, 2], eq.tip_rot[2, 2])
    assert bend == pytest.approx(L * stretch / radius, rel=1e-5)
    assert radius == pytest.approx(4 * EI / moment, rel=0.01)  # vs the composite's


def test_tight_holes_give_the_disk_design_torsional_stiffness(seg3):
    """A straight segment under a pure torque twists by T L / GJ_eff with GJ_eff of
    sim_backend.disks at hole_fit 1: the resolved S-bends confirm 12 E I_b r^2 / h^2."""
    gj = CosseratRobot(SEG3, hole_fit=1.0).torsional_stiffness_nm2[0]
    torque = 0.1 * gj / L
    eq = seg3.solve_forces(np.zeros(3), [0, 0, 0, 0, 0, torque])
    twist = math.atan2(eq.tip_rot[1, 0], eq.tip_rot[0, 0])
    assert twist == pytest.approx(torque * L / gj, rel=1e-3)
    # displacement control: the S-bent spans lengthen the backbones by 6/5 of a helix's
    # (with a helix's excess alone the composite would be 17 % low). The first span's S-bend
    # meets the straight backbone behind the base plate: its end moment 6 E I r u_z / h
    # gives the load cell a configurational force (up to 18 E I r^2 u_z^2 / h^2, 6 mN here)
    # that the continuous composite smears out
    eq = seg3.solve(np.zeros(3), [0, 0, 0, 0, 0, torque])
    comp = CosseratRobot(SEG3, hole_fit=1.0).solve(np.zeros(3), [0, 0, 0, 0, 0, torque])
    assert np.all(eq.tau < 0)
    ei = SEG3.segments[0].bending_stiffness_nm2
    end = 18 * ei * R_PITCH**2 * (twist / L) ** 2 / 5e-3**2
    assert np.abs(eq.tau - comp.tau).max() < end
    assert eq.tau == pytest.approx(comp.tau, rel=0.04)


def test_compliance_is_symmetric_at_a_bent_pose():
    """A conservative model: the tip's rotational compliance is symmetric (Maxwell-Betti).
    It is only with the holes' configurational (Eshelby) force: without it, 5 % asymmetric."""
    rods = RodsRobot(SEG1)
    psi = np.radians([50.0, 90.0])
    psi[0] = np.pi / 2 - psi[0]
    q = SEG1.joint_values(psi)
    e0 = rods.solve(q)
    comp = np.zeros((3, 3))
    for j in range(3):
        w = np.zeros(6)
        w[3 + j] = 1e-4
        e = rods.solve(q, w, guess=e0)
        d = e.tip_rot @ e0.tip_rot.T
        comp[:, j] = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2e-4
    assert np.abs(comp - comp.T).max() < 2e-3 * np.abs(comp).max()


@pytest.mark.parametrize("direction", [(0.0, 0.0, -1.0), (0.0, -1.0, 0.0)])
def test_cross_check_with_the_composite_at_hole_fit_1(direction):
    """Table II robot at C1, gravity, 45 g at the 25 mm probe: tip within 0.1 mm and
    0.5 deg, load-cell forces within 1 % of the largest (measured 0.05-0.10 %); past the
    base plate each backbone carries its configurational force W > 0 on top."""
    robot = truth_robot(corrected=False, gravity=True)
    rods = RodsRobot(robot)
    comp = CosseratRobot(robot, hole_fit=1.0)
    q = TABLE_II.joint_values(C1)
    load = Load("weight", mass_g=45.0, direction=direction, probe_length_m=0.025)

    def w(rot, pos):
        return loads_wrench((load,), 0.0, rot, pos)

    er = rods.solve(q, w)
    ec = solve_by_continuation(comp, q, w, comp.solve(q))
    assert np.linalg.norm(er.tip_pos - ec.tip_pos) < 0.1e-3
    cos = (np.trace(er.tip_rot.T @ ec.tip_rot) - 1) / 2
    assert math.degrees(math.acos(min(1.0, cos))) < 0.5
    scale = np.abs(ec.tau).max()
    assert np.abs(er.tau - ec.tau).max() < 0.01 * scale
    st = rods.span_states(er)
    axial = np.array([-st["wrench"][ch[0], 2] for ch in rods._c["chains"]])
    assert np.all(axial - er.tau > 0)  # the configurational force W = m^T K^-1 m / 2


def test_loose_holes_closed_forms_and_torsion():
    """Loose holes (position only): the cantilever is beam theory; a straight segment's
    torsional stiffness lies between the composite's hole_fit 0 (the central backbone
    alone, the long-segment limit) and the composite G J: x0.33, 0.35, 0.41 for segments 1-3
    alone, the issue's x0.26-0.41 for free secondaries, because the spans next to the
    clamped end disk and the guided base must bend from the disk normal onto the helix."""
    for k, ratio in enumerate([0.326, 0.352, 0.406]):
        one = replace(TABLE_II, segments=TABLE_II.segments[k : k + 1])
        length = one.segments[0].length_m
        ei = one.segments[0].bending_stiffness_nm2
        rods = RodsRobot(one, hole_fit=0.0)
        if k == 2:
            eq = rods.solve_forces(np.zeros(3), [0.01, 0, 0, 0, 0, 0])
            assert eq.tip_pos[0] == pytest.approx(0.01 * length**3 / (12 * ei), rel=1e-3)
        gj_comp = CosseratRobot(one).torsional_stiffness_nm2[0]
        gj_free = CosseratRobot(one, hole_fit=0.0).torsional_stiffness_nm2[0]
        torque = 0.01 * gj_comp / length
        eq = rods.solve_forces(np.zeros(3), [0, 0, 0, 0, 0, torque])
        gj = torque * length / math.atan2(eq.tip_rot[1, 0], eq.tip_rot[0, 0])
        assert gj_free < gj < gj_comp
        assert gj / gj_comp == pytest.approx(ratio, abs=0.005)


def test_loose_holes_bent_unloaded_agree_with_the_composite_at_hole_fit_0():
    rods = RodsRobot(SEG3, hole_fit=0.0)
    comp = CosseratRobot(SEG3, hole_fit=0.0)
    psi = np.radians([50.0, 90.0])
    psi[0] = np.pi / 2 - psi[0]
    q = SEG3.joint_values(psi)
    er, ec = rods.solve(q), comp.solve(q)
    assert np.linalg.norm(er.tip_pos - ec.tip_pos) < 10e-6
    assert np.abs(er.tau - ec.tau).max() < 0.01 * np.abs(ec.tau).max()


def test_bad_inputs_and_non_convergence_are_typed_errors(seg3):
    with pytest.raises(ShapeError):
        seg3.solve(np.zeros(4))
    with pytest.raises(NonFiniteError):
        seg3.solve([0.0, math.nan, 0.0])
    with pytest.raises(ShapeError):
        seg3.solve(np.zeros(3), [1.0, 2.0])
    stiff = RodsRobot(SEG3, max_iterations=1)
    with pytest.raises(ConvergenceError):
        stiff.solve(np.array([2e-3, -1e-3, -1e-3]), [0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="hole_fit"):
        RodsRobot(SEG3, hole_fit=0.5)


def test_rods_plant_from_scenario_and_its_keys():
    plant = plant_from_scenario(
        3,
        {
            "plant": {"model": "rods", "background": False, "update_period_s": 0.0},
            "load": [{"kind": "weight", "mass_g": 25.0, "direction": [1.0, 0, 0], "start_s": 1}],
        },
    )
    assert isinstance(plant, CosseratPlant) and isinstance(plant.model, RodsRobot)
    straight = plant.truth()["tau_true_n"]
    # straight, gravity: the composite's forces (each segment's three alike)
    ref = CosseratRobot(truth_robot(corrected=False, gravity=True)).solve(np.zeros(9)).tau
    assert np.allclose(straight, ref, atol=1e-6)
    plant.forces_n(2_000_000_000, np.zeros(9))  # the weight is on
    truth = plant.truth()
    assert truth["wrench"][0] == pytest.approx(25e-3 * 9.81, rel=1e-3)
    assert truth["tau_true_n"][0] > 1.0  # pushed back against the sideways load
    plant.close()
    for table, error, name in [
        ({"model": "rods", "torsional_stiffness_scale": 2.0}, UnknownKeyError, "torsional"),
        ({"model": "rods", "steps_per_segment": 4}, UnknownKeyError, "steps_per_segment"),
        ({"model": "rods", "steps_per_span": 2.5}, BadValueError, "steps_per_span"),
        ({"model": "rods", "hole_fit": 0.5}, BadValueError, "hole_fit"),
        ({"model": "rods", "hole_fit": -1}, BadValueError, "hole_fit"),
    ]:
        with pytest.raises(error, match=name):
            plant_from_scenario(3, {"plant": table})


def test_plant_query_selects_the_rods_truth():
    with pytest.raises(BadValueError, match="hole_fit"):
        open_backend("sim://?plant=rods&hole_fit=0.5")
    loose = plant_from_scenario(3, {"plant": {"model": "rods", "hole_fit": 0, "background": False}})
    assert loose.model.hole_fit == 0.0
    loose.close()

    async def main():
        async with open_backend("sim://?plant=rods&hole_fit=1&process=0") as b:
            model = b.emulator.model.plant.model
            for _ in range(20):
                await b.read_sample()
            return model, b.simulator.truth()

    model, truth = asyncio.run(main())
    assert isinstance(model, RodsRobot)
    assert np.all(np.isfinite(truth["tau_true_n"]))
