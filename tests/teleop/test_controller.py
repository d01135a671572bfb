"""The controller and its supervisor rules, cycle by cycle on an ideal-actuator harness.

Each rule injects its trigger and measures the reaction in cycles (1 cycle = 1 ms of the
harness clock; no wall-clock time anywhere).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.limits import CommandLimits
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.protocol import Feedback, Mode, MsgType, open_datagram
from continuum_wrench.teleop.safety import State

from .harness import KEY, MODEL, Harness, assert_within_limits


def test_motion_needs_the_local_enable():
    h = Harness()
    h.pose(deadman=False)
    h.cycle()
    for i in range(200):  # the master alone presses and moves
        h.pose((0.002 * i / 200, 0.0, 0.0), deadman=True)
        h.cycle()
    assert h.ctl.state is State.DISABLED and not h.setpoints
    h.ctl.enable()
    h.cycle()
    assert h.ctl.state is State.ARMED  # still no press since the enable
    h.pose((0.002, 0, 0), deadman=False)
    h.cycle()
    h.pose((0.002, 0, 0), deadman=True)
    out = h.cycle()
    assert h.ctl.state is State.ENGAGED and out.motion_active  # the press engages at once
    assert "TELEOP_ENGAGED" in h.codes()


def test_a_session_starting_with_the_deadman_held_must_release_and_press():
    h = Harness()
    h.ctl.enable()
    for _ in range(100):
        h.pose(deadman=True)
        h.cycle()
    assert h.ctl.state is State.ARMED and not h.setpoints
    h.pose(deadman=False)
    h.cycle()
    h.pose(deadman=True)
    h.cycle()
    assert h.ctl.state is State.ENGAGED


@pytest.mark.parametrize("control_rate_hz", [0.0, 250.0])
@pytest.mark.slow
def test_circle_is_followed_and_setpoints_respect_the_limits(control_rate_hz):
    h = Harness(TeleopConfig.from_mapping({"motion": {"control_rate_hz": control_rate_hz}}))
    h.engage()
    anchor = h.tip()
    r, period = 0.01, 2.0  # master circle; the tip follows at position_scale 0.5
    scale = h.cfg.motion.position_scale
    errs = []

    def master(i):
        a = 2 * math.pi * i / (period * 1000)
        h.pose((r * (math.cos(a) - 1), r * math.sin(a), 0.0))

    for i in range(int(period * 1000)):
        master(i)
        h.cycle()
        a = 2 * math.pi * i / (period * 1000)
        target = anchor + scale * np.array([r * (math.cos(a) - 1), r * math.sin(a), 0.0])
        if i > 100:
            errs.append(np.linalg.norm(h.tip() - target))
    # proportional tracking: lag ~ speed / gain = 2 pi 5 mm / 2 s / 60 /s = 0.26 mm
    speed = 2 * math.pi * r * scale / period
    assert max(errs) < 1.3 * speed / h.cfg.motion.gain_per_s, max(errs)
    assert h.ctl.state is State.ENGAGED
    assert_within_limits(h.setpoints)
    t = np.array([t for t, _q in h.setpoints]) * 1e-9
    v = np.diff([q for _t, q in h.setpoints], axis=0) / np.diff(t)[:, None]
    assert np.abs(v).max() <= h.cfg.motion.limit_margin * h.limits.velocity_max_m_s * (1 + 1e-6)
    if control_rate_hz:  # one setpoint per motion update
        assert np.allclose(np.diff(t), 1.0 / control_rate_hz)


def test_command_timeout_holds_after_20_ms_and_decelerates_within_the_limits():
    h = Harness()
    h.engage()
    for i in range(300):  # moving at speed
        h.pose((0.00004 * i, 0.0, 0.0))
        h.cycle()
    assert np.abs(h.ctl._v).max() > 1e-4
    timeout_cycles = round(h.cfg.safety.command_timeout_s * 1000)
    states = [h.cycle() and h.ctl.state for _ in range(timeout_cycles + 30)]
    first_hold = states.index(State.HOLD)
    assert first_hold == timeout_cycles  # fresh through 20 ms, HOLD on the next cycle
    assert all(s is State.ENGAGED for s in states[:first_hold])
    # decelerated to rest within a_max, and held there
    n_before = len(h.setpoints)
    for _ in range(100):
        h.cycle()
    rest = [q for _t, q in h.setpoints[n_before:]]
    assert np.allclose(rest[-1], rest[0], atol=1e-12)
    assert_within_limits(h.setpoints)
    # a fresh command resumes from HOLD (the deadman is still held)
    h.pose((0.012, 0.0, 0.0))
    h.cycle()
    assert h.ctl.state is State.ENGAGED


def test_link_loss_disables_teleop_and_needs_the_deadman_again():
    h = Harness()
    h.engage()
    h.pose((0.001, 0, 0))
    h.cycle()
    link_cycles = round(h.cfg.link.link_timeout_s * 1000)
    states = [h.cycle() and h.ctl.state for _ in range(link_cycles + 5)]
    assert states.index(State.ARMED) == link_cycles  # lost on the first cycle past 0.5 s
    assert "LINK_LOST" in h.codes() and h.rx.session is None
    # the old session cannot come back; a new one with the deadman held does not engage
    assert h.pose((0.001, 0, 0)) == "ended_session"
    h.session = 0x9999
    for _ in range(50):
        h.pose((0.001, 0, 0), deadman=True)
        h.cycle()
    assert h.ctl.state is State.ARMED
    h.pose((0.001, 0, 0), deadman=False)
    h.cycle()
    h.pose((0.001, 0, 0), deadman=True)
    h.cycle()
    assert h.ctl.state is State.ENGAGED


def test_invalid_commands_are_rejected_whole_and_do_not_move():
    h = Harness()
    h.engage()
    for _ in range(50):
        h.pose((0.0, 0.0, 0.0))
        h.cycle()
    q0 = h.q.copy()
    for i in range(30):
        bad = [float("nan"), 0.05, 0.0, 1, 0, 0, 0] if i % 2 else [0.05, 0.0, 0.0, 3.0, 0, 0, 0]
        assert h.command(bad) == "invalid"
        h.cycle()
    assert np.allclose(h.q, q0, atol=1e-12)
    assert "TELEOP_REFUSED_INVALID" in h.codes() and h.rx.counts["invalid"] == 30
    # the valid command before them has timed out meanwhile: HOLD, not motion
    assert h.ctl.state is State.HOLD


@pytest.mark.slow
def test_positions_never_leave_the_windows_nor_the_bend_limits():
    narrow = CommandLimits.symmetric(9, stroke_m=2.6e-3)
    h = Harness(limits=narrow)
    h.engage()
    for i in range(1500):  # far beyond the workspace: 0.1 m of master travel
        h.pose((0.0001 * i, 0.0, -0.00005 * i))
        h.cycle()
    qs = np.array([q for _t, q in h.setpoints])
    assert qs.max() <= 2.6e-3 and qs.min() >= -2.6e-3
    assert "TELEOP_REFUSED_POSITION" in h.codes()
    assert_within_limits(h.setpoints, narrow)
    # a wide window: the bend limits stop it instead
    h = Harness()
    h.engage()
    for i in range(1500):
        h.pose((0.0002 * i, 0.0, -0.0001 * i))
        h.cycle()
    limit = np.array([s.bend_limit_rad for s in MODEL.segments])
    for _t, q in h.setpoints:
        psi = MODEL.configuration(q)  # raises OutOfRangeError beyond the bend limits
        assert np.all(np.pi / 2 - psi[0::2] <= limit + 1e-9)


def _push_direction(sign):
    """Master moves along x by sign * 5 mm over 500 cycles."""
    return lambda h, i: h.pose((sign * 1e-5 * min(i, 500), 0.0, 0.0))


def test_soft_force_limit_refuses_increase_and_allows_retreat():
    # find which way along x pushes backbone 0 (dq0 > 0) on a free robot
    free = Harness()
    free.engage()
    q0 = free.q[0]
    for i in range(200):
        _push_direction(+1)(free, i)
        free.cycle()
    push = +1 if free.q[0] > q0 else -1
    # backbone 0 compressed above the soft limit (8.5 N)
    h = Harness(forces=lambda q: np.array([9.0] + [0.0] * 8))
    h.engage()
    start = h.q[0]
    for i in range(200):
        _push_direction(push)(h, i)
        h.cycle()
    assert h.q[0] - start < 5e-7  # at most a deceleration's worth, here none
    assert "TELEOP_REFUSED_FORCE" in h.codes()
    # the retreat (the other way) is allowed
    h2 = Harness(forces=lambda q: np.array([9.0] + [0.0] * 8))
    h2.engage()
    start = h2.q[0]
    for i in range(200):
        _push_direction(-push)(h2, i)
        h2.cycle()
    assert h2.q[0] - start < -1e-5
    assert "TELEOP_REFUSED_FORCE" not in h2.codes()


def test_hard_force_limit_faults_on_the_third_consecutive_sample_and_latches():
    level = {"tau": 0.0}
    h = Harness(forces=lambda q: np.array([level["tau"]] + [0.0] * 8))
    h.engage()
    faults = []
    for k, tau in enumerate([10.0, 10.0, 1.0, 10.0, 10.0, 10.0, 1.0, 1.0]):
        level["tau"] = tau
        h.pose((0.0, 0.0, 0.0))
        out = h.cycle()
        faults.append(out.fault)
        if k < 5:
            assert h.ctl.state is State.ENGAGED
    assert [f is not None for f in faults] == [False] * 5 + [True, False, False]
    assert h.ctl.state is State.FAULT and faults[5][0] == "TELEOP_FORCE_HARD_LIMIT"
    # latched: deadman presses and enables do nothing until reset
    h.ctl.enable()
    for d in (False, True, False, True):
        h.pose(deadman=d)
        h.cycle()
    assert h.ctl.state is State.FAULT
    h.ctl.reset()
    h.cycle()
    assert h.ctl.state is State.DISABLED and not h.ctl.local_enable  # enable needed again
    h.engage()
    assert h.ctl.state is State.ENGAGED
    assert {"TELEOP_FAULT", "TELEOP_DISABLED"} <= set(h.codes())


def test_a_service_hold_is_a_teleop_fault():
    h = Harness()
    h.engage()
    h.holding = True
    h.pose()
    out = h.cycle()
    assert h.ctl.state is State.FAULT and out.setpoints_m is None
    assert out.fault is None  # the service already latched its own


def test_clutch_decouples_and_recouples_without_a_jump():
    h = Harness()
    h.engage()
    for i in range(200):
        h.pose((0.0, 0.0, 0.0), clutch=True if i >= 100 else False)
        h.cycle()
    q_before = h.q.copy()
    for i in range(300):  # the hand moves 6 mm with the clutch pressed
        h.pose((2e-5 * i, 0.0, 0.0), clutch=True)
        h.cycle()
    assert np.allclose(h.q, q_before, atol=1e-9)
    h.pose((0.006, 0.0, 0.0), clutch=False)  # released: re-anchored where the hand is
    h.cycle()
    for _ in range(50):
        h.pose((0.006, 0.0, 0.0))
        h.cycle()
    assert np.allclose(h.q, q_before, atol=1e-9)
    tip0 = h.tip()
    for i in range(300):
        h.pose((0.006 + 1e-5 * i, 0.0, 0.0))
        h.cycle()
    for _ in range(200):
        h.pose((0.009, 0.0, 0.0))
        h.cycle()
    moved = h.tip() - tip0
    assert abs(moved[0] - 0.5 * 0.003) < 1e-4, moved


def test_twist_mode_moves_at_the_scaled_speed():
    h = Harness()
    h.engage()
    tip0 = h.tip()
    for _ in range(1000):
        h.command([0.0, 0.004, 0.0, 0.0, 0.0, 0.0, 0.0], mode=Mode.TWIST)
        h.cycle()
    moved = h.tip() - tip0
    expect = 0.5 * 0.004 * 1.0  # position_scale x speed x 1 s
    assert abs(moved[1] - expect) < 0.15 * expect, moved
    assert abs(moved[0]) < 2e-4 and abs(moved[2]) < 2e-4


@pytest.mark.slow
def test_dls_moves_out_of_the_straight_pose_in_any_direction():
    for direction in ((1.0, 0.0), (0.0, 1.0), (-0.7, 0.7)):
        h = Harness(psi0_deg=[90.0, 0.0, 90.0, 0.0, 90.0, 0.0])
        h.engage()
        tip0 = h.tip()
        for i in range(800):
            s = 4e-6 * min(i, 500)
            h.pose((direction[0] * s, direction[1] * s, 0.0))
            h.cycle()
        moved = (h.tip() - tip0)[:2]
        want = 0.5 * 0.002 * np.array(direction)
        assert np.all(np.isfinite(h.q))
        assert np.linalg.norm(moved - want) < 0.2 * np.linalg.norm(want), (direction, moved)


def _feedback(h):
    return [open_datagram(KEY, d, MsgType.FEEDBACK) for d, _a in h.sent]


def test_force_feedback_scaled_rotated_filtered_clamped_and_zeroed_when_invalid():
    wrench = np.array([0.2, -0.1, 0.05, 0.0, 0.0, 0.0])
    hung = {"on": False}  # hung after the engage (the engage tares what is there before)

    def forces(q):
        return MODEL.backbone_forces(MODEL.configuration(q), wrench if hung["on"] else 0 * wrench)

    cfg = TeleopConfig.from_mapping(
        {
            "feedback": {"force_scale": 2.0, "max_force_n": 10.0, "cutoff_hz": 30.0},
            "motion": {"master_rotation_deg": [0.0, 0.0, 90.0]},
        }
    )
    valid = {"v": True}
    h = Harness(cfg, forces=forces, valid=lambda: valid["v"])
    h.engage()
    hung["on"] = True
    for _ in range(150):
        h.pose()
        h.cycle()
    fbs = [f for f in _feedback(h) if f.flags & 2][1:]  # from the first loaded cycle on
    assert all(isinstance(f, Feedback) and f.session == h.session for f in fbs)
    m = cfg.motion.master_rotation()
    want = 2.0 * (m.T @ wrench[:3])
    alpha = 1 - math.exp(-2 * math.pi * 30.0 * 1e-3)
    assert np.allclose(fbs[0].force_n, alpha * want, rtol=1e-6, atol=1e-9)  # first-order step
    assert np.allclose(fbs[-1].force_n, want, rtol=1e-4)  # settled
    assert fbs[-1].flags & 1 and fbs[-1].flags & 2 and fbs[-1].ack_seq == h.seq
    valid["v"] = False
    h.pose()
    h.cycle()
    assert _feedback(h)[-1].force_n == (0.0, 0.0, 0.0)
    # clamp
    cfg2 = TeleopConfig.from_mapping({"feedback": {"force_scale": 50.0, "max_force_n": 1.5}})
    h2 = Harness(cfg2, forces=forces)
    hung["on"] = False
    h2.engage()
    hung["on"] = True
    for _ in range(150):
        h2.pose()
        h2.cycle()
    f = np.array(_feedback(h2)[-1].force_n)
    assert np.linalg.norm(f) == pytest.approx(1.5)
    assert np.allclose(f / np.linalg.norm(f), wrench[:3] / np.linalg.norm(wrench[:3]))


@pytest.mark.slow
def test_the_feedback_is_tared_at_each_engage_not_at_hold_or_clutch():
    """The wrench estimated at rest while ARMED reads zero after the press (an F/T tare):
    a bias there before the engage is not felt, a load hung after it is, whole; a
    HOLD -> ENGAGED (stale commands) and a clutch release keep the tare (the robot may
    be touching something); a release and a new press re-tare; tare_window_s = 0 never."""
    bias = np.array([0.05, 0.12, -0.16, 0.0, 0.0, 0.0])  # the users' 0.2 N at rest
    load = np.array([0.0, -0.1, 0.0, 0.0, 0.0, 0.0])
    on = {"load": False}

    def forces(q):
        w = bias + (load if on["load"] else 0.0)
        return MODEL.backbone_forces(MODEL.configuration(q), w)

    def settled(h, n=300, **kw):
        for _ in range(n):
            h.pose(**kw)
            h.cycle()
        return np.array(_feedback(h)[-1].force_n)

    h = Harness(forces=forces)
    h.ctl.enable()
    settled(h, 200, deadman=False)  # ARMED at rest: the tare's window
    h.pose(deadman=True)
    h.cycle()
    assert "TELEOP_TARE" in h.codes()
    assert np.allclose(h.ctl.feedback_tare[:3], bias[:3], atol=1e-6)
    assert np.linalg.norm(settled(h)) < 1e-6  # nothing touching: nothing felt
    on["load"] = True
    assert np.allclose(settled(h), load[:3], atol=1e-5)  # the load, whole
    h.run(40)  # no commands: HOLD
    assert h.ctl.state is State.HOLD
    assert np.allclose(settled(h), load[:3], atol=1e-5)  # ENGAGED again, same tare
    settled(h, 20, clutch=True)
    assert np.allclose(settled(h), load[:3], atol=1e-5)  # clutch released, same tare
    assert h.codes().count("TELEOP_TARE") == 1
    settled(h, 200, deadman=False)  # released: ARMED with the load on
    h.pose(deadman=True)
    h.cycle()
    assert h.codes().count("TELEOP_TARE") == 2
    assert np.linalg.norm(settled(h)) < 1e-5  # the new press tares the load out
    off = Harness(TeleopConfig.from_mapping({"feedback": {"tare_window_s": 0.0}}), forces=forces)
    off.engage()
    assert np.allclose(settled(off), (bias + load)[:3], atol=1e-5)


def test_feedback_is_zero_when_not_coupled_and_sent_at_the_configured_rate():
    cfg = TeleopConfig.from_mapping({"feedback": {"rate_hz": 100.0}})
    w = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0]
    h = Harness(cfg, forces=lambda q: MODEL.backbone_forces(MODEL.configuration(q), w))
    h.ctl.enable()
    for _ in range(100):  # ARMED: deadman released
        h.pose(deadman=False)
        h.cycle()
    fbs = _feedback(h)
    assert 9 <= len(fbs) <= 11  # 100 Hz for 100 ms
    assert all(f.force_n == (0.0, 0.0, 0.0) and not f.flags & 2 for f in fbs)


def test_every_transition_is_an_event_and_a_status_record():
    h = Harness()
    h.engage()
    for _ in range(40):
        h.cycle()  # timeout -> HOLD
    codes = h.codes()
    assert codes.count("TELEOP_ARMED") == 1 and codes.count("TELEOP_ENGAGED") == 1
    assert codes.count("TELEOP_HOLD") == 1
    topics = [t for out in h.outs for t, _r in out.records]
    assert "/teleop/status" in topics and "/teleop/target" in topics and "/teleop/tip" in topics


def test_the_sample_sequence_wrapping_does_not_restart_the_motion():
    h = Harness()
    h.k = 65536 - 300  # the board's 16-bit sequence wraps while the tip moves
    h.engage()
    for i in range(600):
        h.pose((2e-5 * i, 0.0, 0.0))
        h.cycle()
        if h.k % 65536 == 0:
            anchor = h.ctl._anchor
    assert h.ctl._anchor is anchor  # not re-anchored at the wrap
    assert_within_limits(h.setpoints)
    assert h.ctl.state is State.ENGAGED


@settings(max_examples=15, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-0.03, 0.03),
            st.floats(-0.03, 0.03),
            st.floats(-0.03, 0.03),
            st.booleans(),
            st.booleans(),
            st.integers(1, 40),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_any_master_behaviour_keeps_every_setpoint_within_the_limits(segments):
    """Random jumps, deadman and clutch toggles and silences: rate, window, bend limits."""
    h = Harness(TeleopConfig.from_mapping({"motion": {"control_rate_hz": 500.0}}))
    h.engage()
    for x, y, z, deadman, clutch, n in segments:
        for i in range(n * 5):
            if i < n * 4:  # then a silence of n cycles
                h.pose((x, y, z), deadman=deadman, clutch=clutch)
            h.cycle()
    assert_within_limits(h.setpoints)
    limit = np.array([s.bend_limit_rad for s in MODEL.segments])
    for _t, q in h.setpoints:
        psi = MODEL.configuration(q)
        assert np.all(np.pi / 2 - psi[0::2] <= limit + 1e-9)


def test_command_age_is_measured_on_the_link_clock_when_the_loop_runs_on_another():
    """On a simulated rig the loop's clock is the board's (paced: behind the wall clock by
    up to a lockstep window). Commands are stamped on the link's monotonic clock, so their
    age is measured there: a loop clock 8 ms behind must not make a command 8 ms younger."""
    from continuum_wrench.teleop.controller import TeleopController

    from .harness import KEY, LIMITS, MODEL

    def first_hold(lag_ns: int) -> int:
        h = Harness()
        h.ctl = TeleopController(
            MODEL,
            LIMITS,
            KEY,
            h.rx,
            lambda d, a: h.sent.append((d, a)),
            h.cfg,
            realtime_ns=lambda: h.now,
            link_clock_ns=lambda: h.now + lag_ns,  # the link's clock; the loop's is h.now
        )
        h.engage()
        h.now += lag_ns  # the datagram arrives on the link's clock
        h.pose()
        h.now -= lag_ns
        states = [h.cycle() and h.ctl.state for _ in range(60)]
        return states.index(State.HOLD)

    timeout_cycles = round(Harness().cfg.safety.command_timeout_s * 1000)
    assert first_hold(0) == first_hold(8_000_000) == timeout_cycles + 1


def test_pose_records_follow_each_motion_update_at_the_control_rate():
    """At 250 Hz the target and tip records come in the cycle after each update (not in the
    update's own cycle), once per update, while ENGAGED or HOLD; the tip is the measured one
    of the cycle that records it."""
    h = Harness(TeleopConfig.from_mapping({"motion": {"control_rate_hz": 250.0}}))
    h.engage()
    qs = []
    for i in range(400):
        if i % 2 == 0:
            h.pose((0.003 * math.sin(i / 100), 0.0, 0.0))
        qs.append(h.q.copy())  # the positions the controller sees in this cycle
        h.cycle()
    outs = h.outs[-400:]
    moved = [o.setpoints_m is not None for o in outs]
    tips = [{t: r for t, r in o.records if t in ("/teleop/tip", "/teleop/target")} for o in outs]
    has_tip = ["/teleop/tip" in r for r in tips]
    assert all(("/teleop/target" in r) == ("/teleop/tip" in r) for r in tips)
    assert 95 <= sum(moved) <= 105 and abs(sum(has_tip) - sum(moved)) <= 1  # 250 Hz
    assert not any(m and t for m, t in zip(moved, has_tip, strict=True))  # never together
    assert all(moved[k - 1] for k in range(1, 400) if has_tip[k])  # the cycle after one
    for k in [k for k in range(400) if has_tip[k]][::10]:
        _r, p = MODEL.tip_pose(h.est(qs[k], np.zeros(9)).psi)
        assert np.allclose(tips[k]["/teleop/tip"].position_m, p, atol=1e-12)
    for _ in range(40):  # timeout -> HOLD: still recorded
        h.cycle()
    assert h.ctl.state is State.HOLD
    assert any(t == "/teleop/tip" for o in h.outs[-8:] for t, _r in o.records)
