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


@pytest.mark.parametrize("fit", [0.0, 0.5, 1.0])
def test_pure_torque_twists_by_tl_over_gj_and_backbones_become_helices(fit):
    """Force control with slack backbones: twist = T L / GJ_eff; each backbone is a helix of
    length sqrt(L^2 + (r phi)^2) in loose holes, its spans S-bend in tight ones (6/5 of the
    helix's excess length: sqrt(L^2 + (1 + hole_fit / 5) (r phi)^2))."""
    model = CosseratRobot(ONE, hole_fit=fit)
    gj = model.torsional_stiffness_nm2[0]
    torque = 0.5 * gj / L  # 0.5 rad
    eq = model.solve_forces(np.zeros(3), [0, 0, 0, 0, 0, torque])
    phi = _twist(eq.tip_rot)
    assert phi == pytest.approx(torque * L / gj, rel=1e-6)
    assert np.allclose(eq.tip_pos, [0, 0, L], atol=1e-12)
    rho = R * math.sqrt(1.0 + fit / 5.0)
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
    # primary: v3 = 1 + 3 t cos(a) / EA; backbone path-length rate c = sqrt(cl^2 + (r phi/L)^2)
    uz = phi / L
    v3 = eq.tip_pos[2] / L
    rho2 = R * R * (1.0 + fit / 5.0)
    c = math.hypot(v3, math.sqrt(rho2) * uz)
    assert v3 == pytest.approx(1.0 + 3.0 * t * (v3 / c) / EA, rel=1e-8)
    assert eq.lengths[0] == pytest.approx(L * c, rel=1e-8)
    assert eq.lengths[0] - L == pytest.approx(-t * L / EA, rel=1e-6)  # axial spring, q = 0
    assert torque == pytest.approx((gj - 3.0 * t * rho2 / c) * uz, rel=1e-6)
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


def test_untwisted_equilibrium_is_the_first_order_models():
    """Unloaded, gravity off: no twist, so the helix terms vanish and hole_fit changes
    nothing (the first-order model is exact for an untwisted robot)."""
    q = TABLE_II.joint_values(np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0]))
    old = CosseratRobot(TABLE_II).solve(q)
    new = CosseratRobot(TABLE_II, hole_fit=1.0).solve(q)
    assert np.allclose(new.tau, old.tau, atol=1e-6)
    assert np.allclose(new.tip_pos, old.tip_pos, atol=1e-9)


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
