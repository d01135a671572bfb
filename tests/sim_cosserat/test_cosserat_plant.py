"""The Cosserat truth plant: scenario dispatch, loads, friction, background solving."""

from __future__ import annotations

import numpy as np
import pytest

from continuum_wrench.constants import GRAM_FORCE_N
from continuum_wrench.errors import BadValueError, ConvergenceError, UnknownKeyError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.cosserat import CosseratRobot
from continuum_wrench.sim_backend.cosserat_plant import CosseratPlant
from continuum_wrench.sim_backend.plant import (
    Load,
    RobotPlant,
    backbone_friction,
)
from continuum_wrench.sim_backend.truth_plant import plant_from_scenario

ARC = RobotModel.reference()
PSI = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
Q = ARC.joint_values(PSI)
WEIGHT = {"kind": "weight", "mass_g": 25.0, "direction": [1.0, 0.0, 0.0], "start_s": 1.0}


def cosserat(**plant) -> CosseratPlant:
    plant.setdefault("background", False)
    plant.setdefault("update_period_s", 0.0)
    p = plant_from_scenario(3, {"plant": {"model": "cosserat", **plant}, "load": [WEIGHT]})
    assert isinstance(p, CosseratPlant)
    return p


def test_scenario_dispatch():
    assert isinstance(plant_from_scenario(3, None), RobotPlant)
    assert isinstance(plant_from_scenario(3, {"plant": {"model": "arc"}}), RobotPlant)
    plant = cosserat()
    assert plant.model.steps_per_segment == 10
    assert not plant.background


@pytest.mark.parametrize(
    ("table", "error", "name"),
    [
        ({"model": "fem"}, BadValueError, "model"),
        ({"model": 3}, BadValueError, "model"),
        ({"model": "cosserat", "corrected": True}, UnknownKeyError, "corrected"),
        ({"model": "cosserat", "preload_stiffness": True}, UnknownKeyError, "preload_stiffness"),
        ({"model": "cosserat", "steps_per_segmnet": 5}, UnknownKeyError, "steps_per_segmnet"),
        ({"model": "cosserat", "steps_per_segment": 2.5}, BadValueError, "steps_per_segment"),
        ({"model": "cosserat", "poisson_ratio": 0.7}, BadValueError, "poisson_ratio"),
        ({"model": "arc", "steps_per_segment": 5}, UnknownKeyError, "steps_per_segment"),
    ],
)
def test_bad_plant_keys_are_rejected_by_name(table, error, name):
    with pytest.raises(error, match=name):
        plant_from_scenario(3, {"plant": table})


def test_truth_has_the_arc_plants_keys_and_follows_the_weight():
    plant = cosserat()
    arc_plant = plant_from_scenario(3, {"load": [WEIGHT]})
    arc_plant.forces_n(0, Q)
    before = plant.forces_n(0, Q)
    truth = plant.truth()
    assert set(truth) == set(arc_plant.truth())
    np.testing.assert_allclose(truth["wrench"], 0.0, atol=1e-15)
    after = plant.forces_n(int(2e9), Q)
    truth = plant.truth()
    load = Load("weight", mass_g=25.0, direction=(1.0, 0.0, 0.0))
    expected = load.wrench_on_end_disk(2.0, truth["tip_rotation"], truth["tip_position_m"])
    np.testing.assert_allclose(truth["wrench"], expected, atol=1e-12)
    assert np.max(np.abs(after - before)) > 0.1 * 25 * GRAM_FORCE_N
    # the same equilibrium as the model's own solve (gravity on: the truth robot's masses)
    eq = plant.model.solve(Q, lambda r, p: load.wrench_on_end_disk(2.0, r, p))
    np.testing.assert_allclose(truth["tau_true_n"], eq.tau, atol=1e-7)
    np.testing.assert_allclose(truth["psi"], eq.equivalent_psi(), atol=1e-9)


def test_friction_is_the_shared_model():
    plant = cosserat(friction_coulomb_n=0.01, friction_static_n=0.02)
    plant.forces_n(0, Q)
    held = plant.truth()["tau_measured_n"]
    step = np.zeros(9)
    step[0] = 1e-5
    measured = plant.forces_n(1_000_000, Q + step)
    truth = plant.truth()
    np.testing.assert_allclose(
        measured, backbone_friction(held, truth["tau_true_n"], step, 0.01, 0.02)
    )
    assert measured[0] == pytest.approx(truth["tau_true_n"][0] + 0.01)  # pushed: reads more


def test_update_period_streams_the_last_equilibrium():
    plant = cosserat(update_period_s=0.005)
    first = plant.forces_n(0, Q)
    assert np.array_equal(plant.forces_n(1_000_000, Q * 1.01), first)  # 1 ms later: held
    assert not np.array_equal(plant.forces_n(6_000_000, Q * 1.01), first)


def test_background_solver_matches_the_inline_one():
    inline = cosserat(friction_coulomb_n=0.0, friction_static_n=0.0)
    bg = cosserat(background=True, friction_coulomb_n=0.0, friction_static_n=0.0)
    try:
        ramp = [Q * k / 20 for k in range(1, 21)]
        for k, q in enumerate(ramp):  # a move: the background plant answers at once
            bg.forces_n(k * 1_000_000, q)
        assert bg.wait_idle(10.0)
        out = bg.forces_n(21 * 1_000_000, Q)
        assert bg.wait_idle(10.0)
        out = bg.forces_n(22 * 1_000_000, Q)
        ref = inline.forces_n(0, Q)
        np.testing.assert_allclose(out, ref, atol=1e-6)
        stats = bg.stats()
        assert stats["solves"] >= 2 and stats["failures"] == 0
        bg.set_loads([{"kind": "wrench", "wrench": [0.05, 0, 0, 0, 0, 0]}])
        bg.forces_n(23 * 1_000_000, Q)
        assert bg.wait_idle(10.0)
        np.testing.assert_allclose(bg.truth()["wrench"], [0.05, 0, 0, 0, 0, 0])
    finally:
        bg.close()


def test_a_failed_solve_is_raised_not_streamed():
    load = Load("weight", mass_g=50.0, direction=(1.0, 0.0, 0.0), start_s=1.0)
    for background in (False, True):
        plant = CosseratPlant(
            CosseratRobot(ARC), [load], update_period_s=0.0, background=background
        )
        plant.forces_n(0, np.zeros(9))
        # then a solver that cannot reach its tolerance
        plant.model = CosseratRobot(ARC, tolerance_n=1e-300, max_iterations=3)
        with pytest.raises(ConvergenceError):
            plant.forces_n(int(2e9), Q)
            plant.wait_idle(30.0)
        with pytest.raises(ConvergenceError):  # and it stays failed
            plant.forces_n(int(3e9), Q)
        assert plant.stats()["failures"] == 1
        plant.close()
