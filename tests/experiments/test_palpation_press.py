"""The palpation press controller on a deterministic model of a lagging loop.

The controller must keep the probe within depth_m + depth_tolerance_m of contact and under
the force limit whatever the loop's lag: the samples it decides on can be hundreds of
milliseconds old on a loaded machine, while its setpoints act at once (issue 13: 3.18 mm
instead of 0.5 mm, 115 g, a NaN over the nodule). Here a fake rig runs at 1 kHz of wall
time; the loop processes sample k at tick k + lag(k) (in bursts after a stall, as a loop
catching up does), and the actuators follow the setpoints at once. The truth is the tissue
spring of ``sim_backend.tissue`` at the probe tip of the same kinematics.
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from continuum_wrench.constants import G0
from continuum_wrench.daq.control import ControlInput
from continuum_wrench.daq.pipeline import CycleEstimate
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.ik import probe_pose
from continuum_wrench.experiments.palpation import (
    PressController,
    parse_scan_plan,
    plan_scan,
    point_result,
)

MODEL = RobotModel.reference()
START = np.radians([50.0, 0.0, 50.0, 90.0, 50.0, 180.0])
PLAN_TOML = """
[palpation]
points_m = [[0.005, -0.0055]]
standoff_m = 0.002
registration_tolerance_m = 0.0005
settle_s = 0.05
window_s = 0.05
[tissue]
center_m = [0.0415, -0.0518, 0.1332]
axis = [0.1152, 0.4924, -0.8627]
x_axis = [0.0, 1.0, 0.0]
stiffness_n_m = 150.0
nodule_center_m = [0.005, -0.0055]
nodule_radius_m = 0.003
nodule_stiffness_n_m = 400.0
"""


def _plan(extra: str = "", tissue_shift_m: float = 0.0):
    """The plan, its one planned point, and the truth tissue (shifted along its axis)."""
    data = tomllib.loads(PLAN_TOML.replace("[palpation]", "[palpation]\n" + extra))
    plan = parse_scan_plan(data)
    (pp,) = plan_scan(MODEL, plan, START)
    assert pp.reachable, pp.reason
    truth = plan.tissue
    if tissue_shift_m:
        c = np.asarray(truth.center_m) + tissue_shift_m * np.asarray(truth.axis)
        from dataclasses import replace

        truth = replace(truth, center_m=tuple(c.tolist()))
    return plan, pp, truth


class FakeRig:
    """1 kHz ticks of wall time; the loop processes samples up to tick - lag(tick)."""

    def __init__(
        self, plan, pp, truth, lag=lambda k: 0, noise_n=0.0, seed=1, jump=None, freeze=None
    ):
        self.plan, self.pp, self.truth = plan, pp, truth
        self.q_start = MODEL.joint_values(pp.psi_standoff)
        self.ctrl = PressController(plan, pp, self.q_start, MODEL.joint_values(pp.line_psi))
        self.lag, self.noise = lag, noise_n
        self.rng = np.random.default_rng(seed)
        self.jump = jump  # (sample, metres along -normal added to the sample's positions)
        self.freeze = freeze  # from this tick on the actuators stop following
        self.samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.q = self.q_start.copy()
        self.true_depth_max = 0.0
        self.true_force_max = 0.0
        self.faults: list[tuple[str, str]] = []
        self.processed = 0

    def _pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """psi and probe tip of q, which the controller keeps on its approach line (from a
        fine table of the line: the rig stays fast)."""
        c = self.ctrl
        if not hasattr(self, "_table"):
            s = np.linspace(c.s_start, c.s_end, 4001)
            psi = MODEL.configuration(np.array([c.q_of(v) for v in s]))
            tip, _ = probe_pose(MODEL, psi, self.plan.probe_length_m)
            self._table = (s, np.hstack([psi, tip]))
        s_tab, rows = self._table
        x = (c.observed_s(q) - s_tab[0]) / (s_tab[1] - s_tab[0])
        x = min(max(x, 0.0), len(rows) - 1.0)
        i = min(int(x), len(rows) - 2)
        row = rows[i] + (x - i) * (rows[i + 1] - rows[i])
        return row[:6], row[6:]

    def _sample(self) -> None:
        psi, tip = self._pose(self.q)
        f = self.truth.contact_force(tip)
        self.true_depth_max = max(self.true_depth_max, self.truth.penetration_m(tip))
        self.true_force_max = max(self.true_force_max, float(np.linalg.norm(f)))
        sensed = f + self.noise * self.rng.standard_normal(3)
        self.samples.append((self.q.copy(), psi, sensed))

    def run(self, max_ticks: int = 30_000) -> PressController:
        c = self.ctrl
        for tick in range(max_ticks):
            self._sample()
            upto = tick - self.lag(tick)
            while self.processed <= upto and not c.finished:
                k = self.processed
                q, psi, f = self.samples[k]
                if self.jump is not None and k >= self.jump[0]:
                    q = c.q_of(c.observed_s(q) + self.jump[1])
                est = CycleEstimate(psi, f, np.zeros(3), True, 1.0, 0.004, 1e-4, 0.3, True)
                inp = ControlInput(
                    tick * 1_000_000, k * 1_000_000, k, q, np.zeros(9), est, False, True
                )
                out = c.step(inp)
                self.processed += 1
                if out.fault is not None:
                    self.faults.append(out.fault)
                frozen = self.freeze is not None and tick >= self.freeze
                if out.setpoints_m is not None and not frozen:
                    self.q = np.asarray(out.setpoints_m, float)  # the actuators follow
            if c.finished:
                return c
        raise AssertionError(f"the controller did not finish in {max_ticks} ticks ({c.phase})")


def _stalls(period: int, stall: int):
    """A loop that falls ``stall`` samples behind once per ``period`` and catches up."""

    def lag(tick: int) -> int:
        return min(tick % period, stall)

    return lag


@pytest.mark.parametrize(
    "lag",
    [lambda k: 0, lambda k: 300, lambda k: 800, _stalls(1500, 900)],
    ids=["on-time", "300ms", "800ms", "stalls"],
)
def test_depth_and_force_bounded_whatever_the_lag(lag):
    plan, pp, truth = _plan()
    rig = FakeRig(plan, pp, truth, lag=lag, noise_n=0.3e-3 * G0)
    ctrl = rig.run()
    res = point_result(MODEL, plan, ctrl)
    assert rig.faults == [] and res.status == "measured", res.note
    k_true = float(truth.stiffness_at(pp.xy_m))
    # from the true surface: the contact threshold's indentation plus the planned depth
    assert rig.true_depth_max <= plan.depth_limit_m + plan.contact_force_n / k_true
    assert ctrl.max_depth_m <= plan.depth_limit_m
    assert res.depth_m == pytest.approx(plan.depth_m, abs=0.02e-3)
    assert 0.0 < res.first_depth_m <= plan.near_lead_m + 0.02e-3
    assert res.stiffness_n_m == pytest.approx(k_true, rel=0.05)
    assert rig.true_force_max <= k_true * (plan.depth_limit_m + 0.2e-3)


def test_a_long_lag_slows_the_approach_instead_of_pushing_deeper():
    plan, pp, truth = _plan()
    quick = FakeRig(plan, pp, truth)
    quick.run()
    slow = FakeRig(plan, pp, truth, lag=lambda k: 800)
    slow.run()
    assert slow.processed > 1.5 * quick.processed  # it took longer ...
    assert slow.true_depth_max <= quick.true_depth_max + 0.03e-3  # ... not deeper


def test_force_limit_is_a_fault_at_the_point():
    plan, pp, truth = _plan("force_limit_g = 10.0")
    rig = FakeRig(plan, pp, truth, lag=lambda k: 800)
    ctrl = rig.run()
    assert [code for code, _ in rig.faults] == ["PALPATE_FORCE_LIMIT"]
    res = point_result(MODEL, plan, ctrl)
    assert res.status == "faulted" and math.isnan(res.stiffness_n_m)
    assert "point 0" in res.note and "force_limit_g 10 g" in res.note
    assert "past contact" in res.note and "limit 0.700 mm" in res.note
    # 0.8 s late, the tip went no deeper than the approach's near lead past contact or,
    # pressing, than the stiffness seen left room for below the limit; pressing on at
    # 1 mm/s it would have reached the 0.5 mm depth (27 g here)
    k_true = float(truth.stiffness_at(pp.xy_m))
    at_contact = plan.contact_force_n + k_true * 0.01e-3  # threshold, 5 samples of travel
    bound = max(plan.force_limit_n, at_contact + k_true * plan.near_lead_m)
    assert rig.true_force_max <= bound + k_true * 0.03e-3
    assert rig.true_force_max < 0.7 * k_true * plan.depth_m


def test_overshoot_is_a_fault_not_a_reading():
    """Samples that show the tip deeper than the depth limit (an actuator overshoot): the
    controller faults at the first such sample."""
    plan, pp, truth = _plan()
    probe = FakeRig(plan, pp, truth)
    probe.run()
    contact_seq = probe.ctrl.contact[2]
    rig = FakeRig(plan, pp, truth, jump=(contact_seq + 100, 1e-3))
    ctrl = rig.run()
    assert [code for code, _ in rig.faults] == ["PALPATE_OVERSHOOT"]
    res = point_result(MODEL, plan, ctrl)
    assert res.status == "faulted" and math.isnan(res.stiffness_n_m)
    assert "exceeds the depth limit 0.700 mm" in res.note
    assert res.max_depth_m > plan.depth_limit_m


def test_tissue_nearer_than_registered_is_met_early_and_bounded():
    """The tissue 1.2 mm nearer than planned (outside the registration tolerance): contact
    is found on the way in; with the loop on time the press keeps its depth."""
    plan, pp, truth = _plan(tissue_shift_m=1.2e-3)
    rig = FakeRig(plan, pp, truth)
    ctrl = rig.run()
    res = point_result(MODEL, plan, ctrl)
    assert res.status == "measured", res.note
    assert ctrl.contact[0] == pytest.approx(-1.2e-3, abs=0.2e-3)
    k_true = float(truth.stiffness_at(pp.xy_m))
    assert rig.true_depth_max <= plan.depth_limit_m + plan.contact_force_n / k_true


def test_no_contact_within_the_approach_limit():
    plan, pp, truth = _plan("approach_limit_m = 0.0015", tissue_shift_m=-3e-3)
    rig = FakeRig(plan, pp, truth)
    ctrl = rig.run()
    res = point_result(MODEL, plan, ctrl)
    assert res.status == "no_contact" and not res.contact and math.isnan(res.stiffness_n_m)
    assert rig.true_force_max == 0.0
    assert np.allclose(rig.q, rig.q_start)  # back at the standoff pose


def test_noise_raises_the_contact_threshold():
    plan, pp, truth = _plan()
    rig = FakeRig(plan, pp, truth, noise_n=2e-3 * G0)  # 2 g of noise per sample
    ctrl = rig.run()
    assert ctrl.threshold_n > 3.0 * plan.contact_force_n
    assert ctrl.contact is not None


def test_actuators_that_stop_following_are_a_fault():
    plan, pp, truth = _plan()
    rig = FakeRig(plan, pp, truth, freeze=800)  # mid-approach, no contact yet
    ctrl = rig.run()
    assert [code for code, _ in rig.faults] == ["PALPATE_STALLED"]
    assert point_result(MODEL, plan, ctrl).status == "faulted"
