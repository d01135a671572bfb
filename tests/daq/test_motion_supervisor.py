"""Pure parts of the service: configuration-space moves and the supervisor rules."""

from __future__ import annotations

import numpy as np
import pytest

from continuum_wrench.daq.motion import (
    PEAK_ACCELERATION,
    PEAK_VELOCITY,
    bend_vectors,
    plan_move,
    psi_from_bend_vectors,
    quintic,
)
from continuum_wrench.daq.pipeline import Estimator
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.errors import CommandError
from continuum_wrench.estimation import RobotModel

MODEL = RobotModel.reference()
GOAL = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
STRAIGHT = np.array([np.pi / 2, 0.0] * 3)


def test_quintic_profile_peaks():
    tau = np.linspace(0, 1, 100001)
    s, ds, dds = quintic(tau)
    assert s[0] == 0 and s[-1] == pytest.approx(1.0)
    assert ds[0] == ds[-1] == 0 and dds[0] == 0 and abs(dds[-1]) < 1e-9
    assert ds.max() == pytest.approx(PEAK_VELOCITY, rel=1e-6)
    assert np.abs(dds).max() == pytest.approx(PEAK_ACCELERATION, rel=1e-4)


def test_bend_vectors_round_trip_and_straight():
    u = bend_vectors(GOAL)
    np.testing.assert_allclose(psi_from_bend_vectors(u, GOAL[1::2]), GOAL, atol=1e-14)
    back = psi_from_bend_vectors(bend_vectors(STRAIGHT), np.array([0.3, 0.2, 0.1]))
    np.testing.assert_allclose(back[1::2], [0.3, 0.2, 0.1])


def test_move_respects_limits_and_is_smooth():
    v_max, a_max = 0.02, 2.0
    traj = plan_move(MODEL, STRAIGHT, GOAL, v_max, a_max)
    t = np.linspace(0, traj.duration_s, 2001)
    q = np.array([traj.setpoints_at(x) for x in t])
    dt = t[1] - t[0]
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert np.abs(v).max() <= v_max
    assert np.abs(a).max() <= a_max
    np.testing.assert_allclose(q[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(q[-1], MODEL.joint_values(GOAL), atol=1e-12)
    assert np.abs(v[0]).max() < 1e-3 * v_max and np.abs(v[-1]).max() < 1e-3 * v_max
    assert traj.done(traj.duration_s) and not traj.done(0.5 * traj.duration_s)


class _CountingModel:
    """The reference model's joint map, optionally bent by a term quadratic in psi,
    counting how often it is evaluated."""

    def __init__(self, bend: float = 0.0) -> None:
        self.bend, self.calls = bend, 0

    def joint_values(self, psi):
        self.calls += 1
        q = MODEL.joint_values(psi)
        return q + self.bend * np.repeat(np.asarray(psi)[..., 0::2] - np.pi / 2, 3, -1) ** 2

    def __getattr__(self, name):
        return getattr(MODEL, name)


@pytest.mark.parametrize("bend", [0.0, 1e-4])
def test_setpoints_follow_the_joint_map_exactly_linear_or_not(bend):
    model = _CountingModel(bend)
    traj = plan_move(model, STRAIGHT, GOAL, 0.02, 2.0)
    before = model.calls
    t = np.linspace(-0.1, traj.duration_s + 0.1, 97)
    q = np.array([traj.setpoints_at(x) for x in t])
    want = np.array([model.joint_values(traj.psi_at(x)) for x in t])
    np.testing.assert_allclose(q, want, rtol=0, atol=1e-15)
    # a map linear in the bend vectors (eq. 10) is not evaluated per call; a bent one is
    per_call = (model.calls - before - len(t)) / len(t)
    assert per_call == (0 if bend == 0.0 else 1)


def test_too_short_move_is_refused():
    with pytest.raises(CommandError, match="needs at least"):
        plan_move(MODEL, STRAIGHT, GOAL, 0.02, 2.0, duration_s=0.01)


def test_estimator_matches_the_model_and_flags_bad_poses():
    est = Estimator(MODEL)
    q = MODEL.joint_values(GOAL)
    w = np.array([0.1, 0.0, -0.2, 0.0, 0.003, 0.0])
    tau = MODEL.backbone_forces(GOAL, w)
    out = est(q, tau)
    assert out.valid and out.configuration_ok
    np.testing.assert_allclose(
        np.concatenate([out.force_n, out.torque_nm]), w, rtol=1e-8, atol=1e-12
    )
    assert out.chi == pytest.approx(0.335, abs=1e-3)
    straight = est(np.zeros(9), np.zeros(9))
    assert not straight.valid and np.all(np.isfinite(straight.force_n))
    too_far = est(np.array([0.02, -0.01, -0.01] + [0.0] * 6), np.zeros(9))
    assert not too_far.configuration_ok and not too_far.valid


def test_supervisor_latches_and_only_reset_clears():
    sup = Supervisor(SupervisorConfig(warmup_samples=0))
    assert sup.observe_sample(0, 0, 0, True, []) == []
    ev = sup.observe_sample(1_000_000, 1, 2, True, [])
    assert [e.code for e in ev] == ["SAMPLE_GAP"] and sup.holding
    for k in range(2, 50):  # good samples do not clear the hold
        assert sup.observe_sample(k * 1_000_000, k, 0, True, []) == []
    assert sup.holding
    reset = sup.reset(60_000_000)
    assert reset.code == "RESET" and not sup.holding


def test_supervisor_rules():
    sup = Supervisor(SupervisorConfig(warmup_samples=0))
    sup.observe_sample(0, 0, 0, True, [])
    stale = sup.observe_sample(60_000_000, 1, 0, True, [])
    assert [e.code for e in stale] == ["STALE_SAMPLES"]
    inv = sup.observe_sample(61_000_000, 2, 0, False, [], motion_active=True)
    assert [e.code for e in inv] == ["ESTIMATE_INVALID"]
    assert sup.observe_sample(62_000_000, 3, 0, False, []) == []  # one event per episode
    sat = sup.observe_sample(63_000_000, 4, 0, True, [3])
    assert [e.code for e in sat] == ["SATURATION"]
    fault = sup.observe_fault(64_000_000, "DEVICE_FAULT", "following error")
    assert fault[0].level == "error"
    assert set(sup.reasons) == {"STALE_SAMPLES", "ESTIMATE_INVALID", "SATURATION", "DEVICE_FAULT"}


def test_cached_estimator_agrees_with_the_model_and_is_order_independent():
    rng = np.random.default_rng(5)
    est = Estimator(MODEL)
    poses = [GOAL, np.radians([50.0, 90.0, 75.0, 30.0, 10.0, 60.0])]
    taus = rng.normal(size=(20, 9))
    first = []
    for k in range(20):
        psi = poses[k % 2]
        out = est(MODEL.joint_values(psi), taus[k])
        ref = MODEL.estimate_wrench(out.psi, taus[k]).wrench
        np.testing.assert_allclose(
            np.concatenate([out.force_n, out.torque_nm]), ref, rtol=1e-10, atol=1e-13
        )
        first.append(np.concatenate([out.force_n, out.torque_nm]).tobytes())
    again = Estimator(MODEL)
    for k in reversed(range(20)):
        out = again(MODEL.joint_values(poses[k % 2]), taus[k])
        assert np.concatenate([out.force_n, out.torque_nm]).tobytes() == first[k]


def test_invalid_estimate_holds_only_while_moving_and_warmup():
    sup = Supervisor(SupervisorConfig(warmup_samples=3))
    assert sup.observe_sample(0, 0, 5, True, []) == []  # warm-up: burst after connecting
    ev = sup.observe_sample(1_000_000, 1, 0, False, [], motion_active=False)
    assert [e.code for e in ev] == ["ESTIMATE_INVALID"] and not sup.holding
    sup.observe_sample(2_000_000, 2, 0, True, [])
    sup.observe_sample(3_000_000, 3, 0, False, [], motion_active=True)
    assert sup.holding and sup.reasons == ["ESTIMATE_INVALID"]
    assert [e.code for e in sup.observe_sample(4_000_000, 4, 1, True, [])] == ["SAMPLE_GAP"]


def test_move_starts_where_the_actuators_are():
    from dataclasses import replace

    traj = plan_move(MODEL, STRAIGHT, GOAL, 0.02, 2.0)
    offset = np.array([3e-6, -1e-6, 2e-6, 0.0, 1e-6, 0.0, 0.0, 0.0, -2e-6])
    traj = replace(traj, q_offset=offset)
    np.testing.assert_allclose(traj.setpoints_at(0.0), offset, atol=1e-15)
    np.testing.assert_allclose(
        traj.setpoints_at(traj.duration_s), MODEL.joint_values(GOAL), atol=1e-12
    )


def test_stuck_cell_latches_until_a_tare_and_a_reset_alone_keeps_the_hold():
    sup = Supervisor(SupervisorConfig(warmup_samples=0), stuck_window=25)
    assert sup.observe_sample(0, 0, 0, True, []) == [] and sup.sensors_ok
    ev = sup.observe_sample(1_000_000, 30, 0, True, [], stuck_channels=(3,))
    assert [e.code for e in ev] == ["LOAD_CELL_STUCK"] and sup.holding and not sup.sensors_ok
    assert "[3]" in ev[0].text and "25 samples" in ev[0].text and "seq 6..30" in ev[0].text
    # still stuck: no second event; recovered: still latched, estimate still untrusted
    assert sup.observe_sample(2_000_000, 31, 0, True, [], stuck_channels=(3,)) == []
    assert sup.observe_sample(3_000_000, 32, 0, True, []) == [] and not sup.sensors_ok
    kept = sup.reset(4_000_000)
    assert "hold kept" in kept.text and sup.holding and sup.reasons == ["LOAD_CELL_STUCK"]
    cleared = sup.tared(5_000_000)
    assert cleared is not None and cleared.code == "STUCK_CLEARED" and sup.sensors_ok
    assert sup.holding  # the tare clears the latch, the reset the hold
    assert sup.observe_sample(6_000_000, 33, 0, True, []) == [] and sup.sensors_ok
    done = sup.reset(7_000_000)
    assert "hold cleared" in done.text and not sup.holding
    assert sup.tared(8_000_000) is None  # nothing latched: nothing to say


def test_saturation_makes_the_estimate_untrusted_only_while_saturated():
    sup = Supervisor(SupervisorConfig(warmup_samples=0))
    ev = sup.observe_sample(0, 0, 0, True, (4,))
    assert [e.code for e in ev] == ["SATURATION"] and not sup.sensors_ok and sup.holding
    sup.observe_sample(1_000_000, 1, 0, True, ())
    assert sup.sensors_ok and sup.holding  # the hold stays until reset
    assert "hold cleared" in sup.reset(2_000_000).text


def test_overrun_holds_on_the_first_sample_older_than_the_budget_once_per_hold():
    sup = Supervisor(SupervisorConfig(warmup_samples=2, overrun_budget_s=0.020))
    ms = 1_000_000
    # warm-up: a backlog after connecting is not an overrun
    assert sup.observe_sample(0, 0, 0, True, [], now_ns=500 * ms) == []
    assert sup.observe_sample(1 * ms, 1, 0, True, [], now_ns=500 * ms) == []
    assert sup.observe_sample(2 * ms, 2, 0, True, [], now_ns=22 * ms) == []  # 20 ms: in budget
    ev = sup.observe_sample(3 * ms, 3, 0, True, [], now_ns=23 * ms + 1)
    assert [e.code for e in ev] == ["LOOP_OVERRUN"] and sup.holding
    assert "20.0 ms old" in ev[0].text and "budget 20 ms" in ev[0].text
    assert sup.observe_sample(4 * ms, 4, 0, True, [], now_ns=60 * ms) == []  # one per hold
    sup.reset(61 * ms)
    again = sup.observe_sample(5 * ms, 5, 0, True, [], now_ns=62 * ms)
    assert [e.code for e in again] == ["LOOP_OVERRUN"]
    assert sup.observe_sample(6 * ms, 6, 0, True, []) == []  # no loop clock: no rule
    sup.reset(7 * ms)
    gap = sup.observe_sample(8 * ms, 9, 2, True, [], now_ns=9 * ms)
    assert [e.code for e in gap] == ["SAMPLE_GAP"]
    # held already: the samples that waited behind the hold's disable add no reason
    assert sup.observe_sample(9 * ms, 10, 0, True, [], now_ns=40 * ms) == []
    assert sup.reasons == ["SAMPLE_GAP"]
