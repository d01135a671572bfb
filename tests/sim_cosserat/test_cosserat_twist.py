"""The physically valid Cosserat truth (hole_fit): helix path length, tension torque and the
torsional stiffness from the disk design (docs/cosserat.md, "Twist")."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import numpy as np
import pytest

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.errors import BadValueError, InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.cosserat import CosseratRobot
from continuum_wrench.sim_backend.disks import segment_torsion
from continuum_wrench.sim_backend.truth_plant import plant_from_scenario

TABLE_II = RobotModel.reference()
ONE = replace(TABLE_II, segments=TABLE_II.segments[-1:])  # segment 3 alone, gravity off
L = ONE.segments[0].length_m
R = ONE.pitch_radius_m
S = ONE.segments[0]
EA = S.youngs_modulus_pa * math.pi / 4 * (S.outer_diameter_m**2 - S.inner_diameter_m**2)


def _twist(rot: np.ndarray) -> float:
    return math.atan2(rot[1, 0], rot[0, 0])


def _uniform_twist(fit: float, tau: float, uz: float) -> dict[str, float]:
    """Closed form of one segment's uniform twist u_z with backbone forces tau (docs):
    c = sqrt(v3^2 + rho^2 u_z^2), W = G J_a u_z^2 / (2 c^2), v3 = 1 + 3 (tau + W) v3 / (c EA),
    torque = (G J_p + 3 (G J_a - rho^2 (tau + W)) / c) u_z."""
    (t,) = segment_torsion(ONE, fit, 5e-3)
    gj_p, gj_a = t.central + fit * t.s_bend, fit * t.secondaries / 3.0
    rho2 = R * R * (1.0 + fit / 5.0)
    v3 = 1.0
    for _ in range(50):
        c = math.sqrt(v3 * v3 + rho2 * uz * uz)
        w = 0.5 * gj_a * uz * uz / (c * c)
        v3 = 1.0 + 3.0 * (tau + w) * (v3 / c) / EA
    torque = (gj_p + 3.0 * (gj_a - rho2 * (tau + w)) / c) * uz
    return {"c": c, "v3": v3, "w": w, "torque": torque}


@pytest.mark.parametrize("fit", [0.0, 0.5, 1.0])
def test_pure_torque_twists_by_tl_over_gj_and_backbones_become_helices(fit):
    """Force control with slack backbones: twist about T L / GJ_eff; each backbone is a helix
    of length sqrt(L^2 + (r phi)^2) in loose holes, its spans S-bend in tight ones (6/5 of the
    helix's excess length: rho^2 = (1 + hole_fit / 5) r^2), and the closed form of the
    uniform twist holds (the secondaries' own-arc torsion and configurational force)."""
    model = CosseratRobot(ONE, hole_fit=fit)
    gj = model.torsional_stiffness_nm2[0]
    torque = 0.5 * gj / L  # 0.5 rad
    eq = model.solve_forces(np.zeros(3), [0, 0, 0, 0, 0, torque])
    phi = _twist(eq.tip_rot)
    assert phi == pytest.approx(torque * L / gj, rel=5e-3)
    form = _uniform_twist(fit, 0.0, phi / L)
    assert form["torque"] == pytest.approx(torque, rel=1e-7)
    assert np.allclose(eq.tip_pos, [0, 0, L * form["v3"]], rtol=0, atol=1e-12)
    assert np.allclose(eq.lengths, L * form["c"], rtol=1e-9)
    if fit == 0.0:
        rho = R
        assert np.allclose(eq.lengths, math.hypot(L, rho * phi), rtol=1e-9)


def test_first_order_model_has_no_helix():
    model = CosseratRobot(ONE)
    gj = model.torsional_stiffness_nm2[0]
    eq = model.solve_forces(np.zeros(3), [0, 0, 0, 0, 0, 0.5 * gj / L])
    assert np.allclose(eq.lengths, L, rtol=1e-12)


@pytest.mark.parametrize("fit", [0.0, 1.0])
def test_tension_torque_of_a_uniformly_twisted_segment(fit):
    """Displacement control at q = 0: the helix stretches the backbones, whose tension adds
    3 |tau| rho^2 / c to the torsional stiffness (rho^2 = (1 + hole_fit / 5) r^2); the length
    law and the torque balance hold in closed form for the uniform twist."""
    model = CosseratRobot(ONE, hole_fit=fit)
    gj = model.torsional_stiffness_nm2[0]
    torque = 1.0 * gj / L  # about 1 rad without the tension torque
    eq = model.solve(np.zeros(3), [0, 0, 0, 0, 0, torque])
    phi = _twist(eq.tip_rot)
    tau = eq.tau
    assert np.all(tau < 0) and np.ptp(tau) < 1e-9 * abs(tau[0])  # equal tensions
    t = tau[0]
    form = _uniform_twist(fit, t, phi / L)
    assert eq.tip_pos[2] == pytest.approx(L * form["v3"], rel=1e-9)
    assert eq.lengths[0] == pytest.approx(L * form["c"], rel=1e-8)
    assert eq.lengths[0] - L == pytest.approx(-t * L / EA, rel=1e-6)  # axial spring, q = 0
    assert torque == pytest.approx(form["torque"], rel=1e-6)
    # the tension torque stiffens: less twist than T L / GJ_eff
    assert phi < 0.95 * torque * L / gj


def test_torsional_stiffness_from_the_disk_design_table_ii():
    """hole_fit 0 < 1; tight holes at 5 mm pitch: x5.3-5.7 of the composite G J (the issue's
    figures); free: the central backbone alone, x0.19-0.25 (docs/cosserat.md)."""
    free = segment_torsion(TABLE_II, 0.0, 5e-3)
    half = segment_torsion(TABLE_II, 0.5, 5e-3)
    tight = segment_torsion(TABLE_II, 1.0, 5e-3)
    ratio_free = [f.effective / f.composite for f in free]
    ratio_tight = [t.effective / t.composite for t in tight]
    assert np.allclose(ratio_tight, [5.66, 5.56, 5.31], atol=0.01)
    assert np.allclose(ratio_free, [0.189, 0.206, 0.25], atol=0.001)
    for f, h, t in zip(free, half, tight, strict=True):
        assert f.effective < h.effective < t.effective
        assert h.effective == pytest.approx(0.5 * (f.effective + t.effective))
    # the S-bend term scales with 1 / h^2
    wide = segment_torsion(TABLE_II, 1.0, 10e-3)
    assert [w.s_bend * 4 for w in wide] == pytest.approx([t.s_bend for t in tight])
    model = CosseratRobot(TABLE_II, hole_fit=1.0, torsional_stiffness_scale=2.0)
    assert model.torsional_stiffness_nm2 == pytest.approx([2 * t.effective for t in tight])


def test_untwisted_equilibrium_is_near_the_first_order_models():
    """Unloaded, gravity off, no twist: the helix terms vanish; what is left is the
    secondaries' bending on their own arcs (stiffness E I_b / c_i and the configurational
    force E I_b u^2 / 2, at most 0.2 N at C1), which moves the tip by micrometres."""
    q = TABLE_II.joint_values(np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0]))
    old = CosseratRobot(TABLE_II).solve(q)
    new = CosseratRobot(TABLE_II, hole_fit=1.0).solve(q)
    ei = [s.bending_stiffness_nm2 for s in TABLE_II.segments]
    bound = 0.5 * max(ei) * (math.radians(60.0) / TABLE_II.segments[0].length_m) ** 2
    assert 1e-3 < np.abs(new.tau - old.tau).max() < 1.2 * bound
    assert np.linalg.norm(new.tip_pos - old.tip_pos) < 20e-6


@pytest.mark.parametrize("bad", [-0.1, 1.5, math.nan, "tight"])
def test_bad_hole_fit_is_a_typed_error(bad):
    with pytest.raises(InputError, match="hole_fit"):
        CosseratRobot(TABLE_II, hole_fit=bad)
    if not isinstance(bad, str):
        with pytest.raises(BadValueError, match="hole_fit"):
            plant_from_scenario(3, {"plant": {"model": "cosserat", "hole_fit": bad}})


def test_scenario_hole_fit_uses_the_spacer_pitch():
    plant = plant_from_scenario(
        3,
        {
            "plant": {
                "model": "cosserat",
                "hole_fit": 1.0,
                "spacer_pitch_m": 10e-3,
                "gravity": False,
                "background": False,
            }
        },
    )
    assert plant.model.hole_fit == 1.0 and plant.model.disk_pitch_m == 10e-3
    plant.close()
    default = plant_from_scenario(3, {"plant": {"model": "cosserat", "background": False}})
    assert default.model.hole_fit is None  # absent: the first-order model
    default.close()


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("sim://?plant=cosserat&hole_fit=1.5", "hole_fit must be a number in"),
        ("sim://?plant=cosserat&hole_fit=loose", "hole_fit must be a number in"),
        ("sim://?plant=cosserat&hole_fit=nan", "hole_fit must be a number in"),
        ("sim://?hole_fit=0.5", "hole_fit needs plant="),
        ("sim://?plant=arc&hole_fit=0.5", "hole_fit needs plant="),
    ],
)
def test_bad_hole_fit_url_is_a_typed_error(url, match):
    with pytest.raises(BadValueError, match=match):
        open_backend(url)


def test_hole_fit_url_selects_the_valid_model():
    async def main():
        async with open_backend("sim://?plant=cosserat&hole_fit=0.25&process=0") as b:
            model = b.emulator.model.plant.model
            await b.read_sample()
            return model.hole_fit, b.simulator.truth()

    fit, truth = asyncio.run(main())
    assert fit == 0.25
    assert np.all(np.isfinite(truth["tau_true_n"]))
