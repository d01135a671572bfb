"""The task-space teleoperation controller: the service's per-cycle hook (``daq.control``).

Each cycle (:meth:`TeleopController.step`):

1. link: session notices and rate-limited drop reports become events; no valid datagram
   for ``link_timeout_s`` ends the session (LINK_LOST).
2. safety: the cycle's events (``teleop.safety.cycle_events``: enable, deadman edges,
   command timeout, link loss, backbone force hard limit, service hold, reset) go through
   the transition table; every transition is an event on ``/events``.
3. motion (coupled = ENGAGED, deadman held, clutch released): the target tip pose is the
   pose at coupling plus the scaled master motion since coupling (POSE mode: clutch-based
   relative pose) or the integral of the scaled master twist (TWIST mode). The tip velocity
   ``gain_per_s`` x (target - commanded pose), clamped, is mapped to bend-vector rates by
   damped least squares on J_nx (``teleop.kinematics``), integrated, clipped to the bend
   limits and turned into actuator setpoints by the coupled joint map (eq. 10) plus the
   common-mode offset found at the start. Refused: steps leaving an actuator's position
   window, steps that increase a backbone force above the soft limit. The step is then
   blended with the previous one so that every actuator's velocity and acceleration stay
   within ``limit_margin`` of the limits (``actuation.limits``); uncoupled, the same rule
   brings the setpoints to rest (HOLD = decelerate and stay).
4. force feedback: the estimated wrench ON the robot, rotated into the master frame,
   scaled, low-pass filtered (first order, ``cutoff_hz``), clamped in magnitude, zero while
   the estimate is invalid or the master is not coupled, goes to the master every cycle
   (or at ``rate_hz``).

Records: ``/teleop/target`` and ``/teleop/tip`` (geometry_msgs/PoseStamped; the tip from the
measured actuator positions) while ENGAGED or HOLD, ``/teleop/feedback`` (WrenchStamped,
master frame) for every feedback datagram, ``/teleop/status`` every 10 cycles and on every
transition.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from continuum_wrench.actuation.limits import CommandLimits
from continuum_wrench.actuation.messages import SEQ_MODULUS
from continuum_wrench.constants import G0
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.motion import bend_vectors
from continuum_wrench.logging.topics import (
    TeleopFeedback,
    TeleopStatus,
    TeleopTarget,
    TeleopTip,
    TopicRecord,
)
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.fastkin import (
    IDENTITY,
    FastKinematics,
    Rot,
    Vec3,
    mat_mul,
    mat_mul_t,
    mat_t_vec,
    mat_vec,
    quat_rot,
    rot_exp,
    rot_log,
    rot_of,
    rot_quat,
)
from continuum_wrench.teleop.kinematics import dls
from continuum_wrench.teleop.link import DROP_CATEGORIES, FeedbackSend, LinkReceiver, Received
from continuum_wrench.teleop.protocol import (
    FLAG_COUPLED,
    FLAG_FAULT,
    FLAG_VALID,
    Mode,
    encode_feedback,
)
from continuum_wrench.teleop.safety import (
    Event,
    State,
    cycle_events,
    force_increasing,
    hard_limit_run,
    run_events,
)

__all__ = ["TeleopController"]

STATUS_EVERY = 10  # cycles between /teleop/status records (and every transition)
#: states in which the controller commands nothing once the setpoints are at rest
_IDLE = (State.DISABLED, State.ARMED, State.FAULT)


@dataclass
class _Anchor:
    mode: int
    master_p: Vec3
    master_r: Rot
    robot_p: Vec3
    robot_r: Rot


class TeleopController:
    """Master commands -> actuator setpoints, plus force feedback (module doc).

    ``receiver`` is the link's :class:`~continuum_wrench.teleop.link.LinkReceiver` (fed by
    the asyncio endpoint); ``send(datagram, addr)`` sends feedback. ``limits`` are the
    backend's command limits. ``realtime_ns`` stamps feedback (CLOCK_REALTIME, the
    protocol's send time); the link's timeouts run on ``link_clock_ns`` (the receive
    stamps' clock), everything else on the loop's clock (``inp.now_ns``).
    The motion (steps 3) runs at ``[motion] control_rate_hz``, or ``control_rate_hz`` given
    here (the runner passes the link's setpoint rate: faster setpoints are not sent), or
    every cycle; supervision and force feedback run every cycle.
    """

    def __init__(
        self,
        model: Any,
        limits: CommandLimits,
        key: bytes,
        receiver: LinkReceiver,
        send: FeedbackSend | None = None,
        config: TeleopConfig | None = None,
        *,
        realtime_ns: Callable[[], int] = time.time_ns,
        control_rate_hz: float | None = None,
        link_clock_ns: Callable[[], int] | None = None,
    ) -> None:
        self.model = model
        self.kin = FastKinematics(model)
        self.limits = limits
        self.key = key
        self.receiver = receiver
        self.send = send
        self.cfg = config or TeleopConfig()
        self.realtime_ns = realtime_ns
        #: the clock of the link's receive stamps (``MasterLink``: ``time.monotonic_ns``);
        #: command age and link timeout are measured on it. None: the loop's clock
        #: (``inp.now_ns``), right when the loop runs on the same clock. On a simulated rig
        #: the loop's clock is the board's (virtual or paced) and lags the wall clock by
        #: up to a lockstep window: against receive stamps, commands would look younger.
        self.link_clock_ns = link_clock_ns
        m, s, f = self.cfg.motion, self.cfg.safety, self.cfg.feedback
        # the motion and feedback run on Python floats (numpy costs microseconds per call
        # on vectors this small): matrices are row-major 9-tuples (teleop.fastkin)
        self._M = rot_of(m.master_rotation())
        self._ow = m.orientation_weight_m_per_rad
        self._rows = 6 if m.orientation_weight_m_per_rad > 0 else 3
        self._bend_lim = [
            max(seg.bend_limit_rad - math.radians(m.bend_margin_deg), 0.0) for seg in model.segments
        ]
        self._min_bend = math.radians(m.min_bend_deg)
        self._lo = [float(x) + m.position_margin_m for x in limits.position_min_m]
        self._hi = [float(x) - m.position_margin_m for x in limits.position_max_m]
        self._vmax = limits.velocity_max_m_s * m.limit_margin
        self._amax = limits.acceleration_max_m_s2 * m.limit_margin
        # actuation.limits.check_setpoints's bounds (the same arithmetic, on floats)
        self._lim_lo = [float(x) for x in limits.position_min_m]
        self._lim_hi = [float(x) for x in limits.position_max_m]
        self._lim_v = limits.velocity_max_m_s * (1 + 1e-9)
        self._lim_a = limits.acceleration_max_m_s2 * (1 + 1e-9)
        self._timeout_ns = int(s.command_timeout_s * 1e9)
        self._link_timeout_ns = int(self.cfg.link.link_timeout_s * 1e9)
        self._fb_period_ns = int(1e9 / f.rate_hz) if f.rate_hz > 0 else 0
        rate = m.control_rate_hz or control_rate_hz or 0.0
        self._ctl_period_ns = int(1e9 / rate) if rate > 0 else 0  # 0: every cycle
        self._last_motion_ns: int | None = None
        # supervisor state
        self.state = State.DISABLED
        self.local_enable = False
        self._reset_request = False
        self._hard_run = 0
        self.fault_reason: str | None = None
        self._session: int | None = None
        self._cmd_seq: int | None = None
        self._deadman_last = True
        # motion state
        self._init = False
        n, nq = model.n_segments, model.n_joints
        self._n = n
        #: bend vectors u_t (flat: ux_1, uy_1, ..., ux_n, uy_n) and their rates
        self._u = [0.0] * (2 * n)
        self._udot = [0.0] * (2 * n)
        self._delta = [0.0] * n
        self._q_off = [0.0] * nq
        self._q = [0.0] * nq
        self._v = [0.0] * nq
        self._anchor: _Anchor | None = None
        self._target_p: Vec3 = (0.0, 0.0, 0.0)
        self._target_r: Rot = IDENTITY
        self._coupled = False
        self._last_now: int | None = None
        self._last_seq = -2
        self._refusing: dict[str, int] = {}
        self._tau: list[float] = []  # this cycle's backbone forces (floats)
        self._transitions: dict[tuple[Any, ...], tuple[State, list[Event]]] = {}
        self._records_due = False  # the target and tip records of the last motion update
        # feedback
        self._filt = [0.0] * 6
        #: the tare subtracted from the feedback (master frame, scaled), set at each engage
        self.feedback_tare = np.zeros(6)
        self._bias = [0.0] * 6
        self._rest: list[float] | None = None  # mean wrench while ARMED (the next tare)
        self._fb_seq = 0
        self._fb_last_ns = 0
        self.feedback_sent = 0
        self._cycles = 0
        #: arrival stamp of the newest sample the controller has seen (loop progress)
        self.last_stamp_ns = 0
        #: receive stamp of the command behind this cycle's setpoints (benchmarks)
        self.setpoint_command_recv_ns: int | None = None
        self.refused: dict[str, int] = {"position": 0, "force": 0, "limits": 0}

    # ------------------------------------------------------------------ operator API
    def enable(self) -> None:
        """Local enable (the service operator): ARMED; the deadman press then engages."""
        self.local_enable = True

    def disable(self) -> None:
        """Withdraw the local enable: DISABLED (the setpoints come to rest)."""
        self.local_enable = False

    def reset(self) -> None:
        """Explicit reset of a latched fault (FAULT -> DISABLED at the next cycle); the local
        enable is withdrawn and must be given again."""
        self._reset_request = True
        self.local_enable = False

    def accept_pending_session(self) -> bool:
        """Accept the refused second session: it replaces the active one (re-arm needed)."""
        return self.receiver.accept_pending()

    # ------------------------------------------------------------------ the cycle
    def step(self, inp: ControlInput) -> ControlOutput:
        """One control cycle (module doc): link, safety, state machine, motion, feedback."""
        now = inp.now_ns
        self.last_stamp_ns = inp.stamp_ns
        self._cycles += 1
        dt = 1e-3 if self._last_now is None else min(max((now - self._last_now) * 1e-9, 1e-6), 0.05)
        self._last_now = now
        self._tau = inp.forces_n.tolist()  # the backbone forces as floats, once a cycle
        events: list[tuple[str, str, str]] = []
        records: list[tuple[str, TopicRecord]] = []
        link_now, link_lost, latest, fresh = self._link_cycle(now, events)
        deadman, prev, replaced = self._deadman_edge(latest)
        fault_out, fault = self._safety(inp)
        old = self._transition(inp, fault, link_lost or replaced, fresh, deadman, prev, events)
        self._note_restart(inp)
        coupled = (
            self.state is State.ENGAGED
            and latest is not None
            and latest.cmd.deadman
            and not latest.cmd.clutch
        )
        if old is State.ARMED and self.state is State.ENGAGED:
            events.append(self._tare(coupled))
        setpoints = self._motion_update(inp, dt, coupled, latest, events, records)
        self._feedback_records(inp, coupled, dt, latest, link_now, deadman, old, records)
        motion_active = coupled and self.cfg.feedback.hold_on_invalid_estimate
        return ControlOutput(
            setpoints_m=setpoints,
            motion_active=motion_active,
            events=events,
            fault=fault_out,
            records=records,
        )

    def _link_cycle(
        self, now: int, events: list[tuple[str, str, str]]
    ) -> tuple[int, bool, Received | None, bool]:
        """Step 1 (link): end a session silent for ``link_timeout_s``, collect the link's
        notices; (link clock now, link lost, newest command, command fresh)."""
        rx = self.receiver
        link_now = now if self.link_clock_ns is None else self.link_clock_ns()
        link_lost = False
        if rx.last_valid_ns is not None and link_now - rx.last_valid_ns > self._link_timeout_ns:
            rx.end_session(f"no valid datagram for {self.cfg.link.link_timeout_s:g} s")
            link_lost = True
        events.extend(rx.poll(link_now))
        latest = rx.latest
        fresh = latest is not None and link_now - latest.recv_ns <= self._timeout_ns
        return link_now, link_lost, latest, fresh

    def _deadman_edge(self, latest: Received | None) -> tuple[bool, bool, bool]:
        """The deadman now and at the previous command, and whether the session was
        replaced (re-arms like a lost link); a repeated command keeps the edge closed."""
        if latest is None:
            return False, False, False
        cmd = latest.cmd
        replaced = False
        if cmd.session != self._session:
            replaced = self._session is not None
            self._session, self._cmd_seq, self._deadman_last = cmd.session, None, True
        deadman = cmd.deadman
        if cmd.seq != self._cmd_seq:
            prev, self._deadman_last, self._cmd_seq = self._deadman_last, deadman, cmd.seq
        else:
            prev = deadman
        return deadman, prev, replaced

    def _safety(self, inp: ControlInput) -> tuple[tuple[str, str] | None, bool]:
        """Step 2 (safety): the backbone force hard limit, then the service hold;
        (fault to report to the service, fault event this cycle)."""
        hard = self.cfg.safety.force_hard_limit_n
        self._hard_run = hard_limit_run(self._hard_run, self._tau, hard)
        if self._hard_run >= self.cfg.safety.hard_limit_samples and self.state is not State.FAULT:
            over = np.flatnonzero(~(np.abs(inp.forces_n) <= hard))
            self.fault_reason = (
                f"backbone force above the hard limit {hard:g} N "
                f"for {self._hard_run} samples (backbones {over.tolist()})"
            )
            return ("TELEOP_FORCE_HARD_LIMIT", self.fault_reason), True
        if inp.holding and self.state is not State.FAULT:
            self.fault_reason = "the service holds motion"
            return None, True
        return None, False

    def _transition(
        self,
        inp: ControlInput,
        fault: bool,
        link_lost: bool,
        fresh: bool,
        deadman: bool,
        prev: bool,
        events: list[tuple[str, str, str]],
    ) -> State:
        """The cycle's events through the transition table; the state before them.

        ``cycle_events`` and ``run_events`` are pure: their result for (state, the cycle's
        seven conditions) is kept (at most 5 x 128 entries; hashing Enum events costs a
        Python call each, about 10 us a cycle)."""
        enabled = self.local_enable and inp.enabled and not inp.holding
        key = (
            int(self.state),
            bool(fault),
            bool(enabled),
            bool(link_lost),
            bool(fresh),
            bool(deadman),
            bool(prev),
            self._reset_request,
        )
        hit = self._transitions.get(key)
        if hit is None:
            evs = cycle_events(
                fault=fault,
                enabled=enabled,
                link_lost=link_lost,
                fresh=fresh,
                deadman=deadman,
                previous_deadman=prev,
                reset=self._reset_request,
            )
            hit = self._transitions[key] = (run_events(self.state, evs), evs)
        new, evs = hit
        self._reset_request = False
        old = self.state
        self.state = new
        if self.state is not old:
            events.append(self._transition_event(old, self.state, evs))
            if self.state is State.DISABLED and old is State.FAULT:
                self._hard_run = 0
        return old

    def _note_restart(self, inp: ControlInput) -> None:
        """(Re)start from the measured positions whenever the controller did not command
        the last sample (a planned move ran, motion was disabled) or is at rest without
        commanding (DISABLED, ARMED); done at the next motion update (an idle cycle only
        notes it: re-deriving the pose every cycle cost the loop ~100 us)."""
        if (
            not inp.enabled
            or inp.holding
            or (inp.seq - self._last_seq) % SEQ_MODULUS != 1
            or (self.state in (State.DISABLED, State.ARMED) and not any(self._v))
        ):
            self._init = False
        self._last_seq = inp.seq

    def _motion_update(
        self,
        inp: ControlInput,
        dt: float,
        coupled: bool,
        latest: Received | None,
        events: list[tuple[str, str, str]],
        records: list[tuple[str, TopicRecord]],
    ) -> np.ndarray | None:
        """Step 3 at the control rate (or at a coupling change): the setpoints, or None;
        the target and tip records while ENGAGED or HOLD, at the control rate: in the cycle
        after the update when the motion runs below the loop's rate (the tip's pose is then
        not evaluated in the update's cycle, the loop's longest)."""
        now = inp.now_ns
        period = self._ctl_period_ns
        if not (
            period == 0
            or self._last_motion_ns is None
            or now - self._last_motion_ns >= 0.9 * period
            or coupled != self._coupled
        ):
            if self._records_due:
                self._pose_records(inp, records)
            return None
        if self._records_due:  # two updates in a row (a coupling change): the last one's
            self._pose_records(inp, records)
        mdt = dt
        if period and self._last_motion_ns is not None:
            mdt = min(max((now - self._last_motion_ns) * 1e-9, 1e-6), 0.05)
        self._last_motion_ns = now
        setpoints = None
        if self.state in _IDLE and not coupled and (not self._init or not any(self._v)):
            # at rest and not commanding: no pose, no step (the board keeps its last
            # setpoint; the start is re-derived when motion resumes); only a refusal
            # episode still open is closed
            self._init = False
            self._coupled = False
            self._episodes({}, events)
        else:
            setpoints = self._move(inp, coupled, latest, mdt, events)
        if setpoints is not None and latest is not None:
            self.setpoint_command_recv_ns = latest.recv_ns
        if self.state in (State.ENGAGED, State.HOLD):
            self._records_due = True
            if period == 0:
                self._pose_records(inp, records)
        return setpoints

    def _pose_records(self, inp: ControlInput, records: list[tuple[str, TopicRecord]]) -> None:
        """The target and the tip from the measured positions, while ENGAGED or HOLD."""
        self._records_due = False
        if self.state in (State.ENGAGED, State.HOLD):
            rm, pm, _ = self.kin.pose_lists(inp.estimate.psi.tolist(), jacobian=False)
            records.append(
                (TeleopTarget.topic, _pose(TeleopTarget, self._target_p, self._target_r))
            )
            records.append((TeleopTip.topic, _pose(TeleopTip, pm, rm)))

    def _move(
        self,
        inp: ControlInput,
        coupled: bool,
        latest: Received | None,
        mdt: float,
        events: list[tuple[str, str, str]],
    ) -> np.ndarray | None:
        """The commanded pose (at the bend floor for the Jacobian), the target update
        while coupled, then the limited step (:meth:`_motion`)."""
        if not self._init:
            self._initialise(inp)
        psi_c = self._psi(self._u)
        jac = None
        psi_e = psi_c
        if coupled:
            # J_u at a bend of at least min_bend_deg (teleop.kinematics.bend_floor)
            floor = math.pi / 2 - self._min_bend
            if any(psi_c[2 * t] > floor for t in range(self._n)):
                psi_e = [min(x, floor) if i % 2 == 0 else x for i, x in enumerate(psi_c)]
            rc, pc, jac = self.kin.pose_lists(psi_e, jacobian=True)
            if psi_e is not psi_c:
                rc, pc, _ = self.kin.pose_lists(psi_c, jacobian=False)
            assert latest is not None
            self._update_target(latest.cmd, pc, rc, mdt)
        else:
            rc, pc, _ = self.kin.pose_lists(psi_c, jacobian=False)
        self._coupled = coupled
        return self._motion(inp, coupled, pc, rc, psi_e, jac, mdt, events)

    def _feedback_records(
        self,
        inp: ControlInput,
        coupled: bool,
        dt: float,
        latest: Received | None,
        link_now: int,
        deadman: bool,
        old: State,
        records: list[tuple[str, TopicRecord]],
    ) -> None:
        """Step 4 (force feedback) and its record; the status record every
        ``STATUS_EVERY`` cycles and on every transition."""
        fb = self._feedback(inp, coupled, dt, latest)
        if fb is not None:
            records.append((TeleopFeedback.topic, TeleopFeedback(fb[:3], fb[3:])))
        if self.state is not old or self._cycles % STATUS_EVERY == 0:
            records.append((TeleopStatus.topic, self._status(link_now, latest, deadman)))

    # ------------------------------------------------------------------ motion
    def _initialise(self, inp: ControlInput) -> None:
        psi = np.asarray(inp.estimate.psi, dtype=float)
        self._u = bend_vectors(psi).reshape(-1).tolist()
        self._delta = psi[1::2].tolist()
        q = np.asarray(inp.positions_m, dtype=float)
        self._q = q.tolist()
        self._q_off = (q - self.model.joint_values(psi)).tolist()
        self._v = [0.0] * len(self._q)
        self._udot = [0.0] * len(self._u)
        self._anchor = None
        self._init = True
        r, p, _ = self.kin.pose_lists(self._psi(self._u), jacobian=False)
        self._target_p, self._target_r = p, r

    def _psi(self, u: list[float]) -> list[float]:
        """psi from bend vectors (``daq.motion.psi_from_bend_vectors`` for one configuration;
        a straight segment keeps its last bending plane)."""
        out = []
        delta = self._delta
        for t in range(self._n):
            ux, uy = u[2 * t], u[2 * t + 1]
            phi = math.hypot(ux, uy)
            if phi > 1e-12:
                delta[t] = math.atan2(uy, ux)
            out.append(math.pi / 2 - phi)
            out.append(delta[t])
        return out

    def _update_target(self, cmd: Any, pc: Vec3, rc: Rot, dt: float) -> None:
        m = self.cfg.motion
        v = cmd.values
        M = self._M
        if not self._coupled or self._anchor is None or self._anchor.mode != cmd.mode:
            pose = cmd.mode == Mode.POSE
            mp = (v[0], v[1], v[2]) if pose else (0.0, 0.0, 0.0)
            mr = quat_rot(v[3], v[4], v[5], v[6]) if pose else IDENTITY
            self._anchor = _Anchor(cmd.mode, mp, mr, pc, rc)
            self._target_p, self._target_r = pc, rc
        a = self._anchor
        if cmd.mode == Mode.POSE:
            mp = a.master_p
            dp = mat_vec(M, v[0] - mp[0], v[1] - mp[1], v[2] - mp[2])
            dr = mat_vec(M, *rot_log(mat_mul_t(quat_rot(v[3], v[4], v[5], v[6]), a.master_r)))
            sp, sr = m.position_scale, m.rotation_scale
            rp = a.robot_p
            self._target_p = (rp[0] + sp * dp[0], rp[1] + sp * dp[1], rp[2] + sp * dp[2])
            self._target_r = mat_mul(rot_exp(sr * dr[0], sr * dr[1], sr * dr[2]), a.robot_r)
        else:
            k = m.position_scale * dt
            lin = mat_vec(M, v[0], v[1], v[2])
            tp = self._target_p
            tp = (tp[0] + k * lin[0], tp[1] + k * lin[1], tp[2] + k * lin[2])
            kr = m.rotation_scale * dt
            w = mat_vec(M, v[3], v[4], v[5])
            self._target_r = mat_mul(rot_exp(kr * w[0], kr * w[1], kr * w[2]), self._target_r)
            lead = (tp[0] - pc[0], tp[1] - pc[1], tp[2] - pc[2])
            d = math.sqrt(lead[0] ** 2 + lead[1] ** 2 + lead[2] ** 2)
            if d > m.max_lead_m:
                f = m.max_lead_m / d
                tp = (pc[0] + lead[0] * f, pc[1] + lead[1] * f, pc[2] + lead[2] * f)
            self._target_p = tp
            e = rot_log(mat_mul_t(self._target_r, rc))
            ang = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
            if ang > 0.5:
                f = 0.5 / ang
                self._target_r = mat_mul(rot_exp(e[0] * f, e[1] * f, e[2] * f), rc)

    def _motion(
        self,
        inp: ControlInput,
        coupled: bool,
        pc: Vec3,
        rc: Rot,
        psi_e: list[float],
        jac: list[tuple[float, ...]] | None,
        dt: float,
        events: list[tuple[str, str, str]],
    ) -> np.ndarray | None:
        m = self.cfg.motion
        refusing: dict[str, str] = {}
        nu = len(self._u)
        udot_des = [0.0] * nu
        q_des = None  # joint values of the desired step, when computed
        if coupled:
            assert jac is not None
            tp = self._target_p
            g = m.gain_per_s
            v = [g * (tp[0] - pc[0]), g * (tp[1] - pc[1]), g * (tp[2] - pc[2])]
            w = [g * x for x in rot_log(mat_mul_t(self._target_r, rc))]
            sv = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
            sw = math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
            if sv > m.max_tip_speed_m_s:
                f = m.max_tip_speed_m_s / sv
                v = [x * f for x in v]
            if sw > m.max_tip_rate_rad_s:
                f = m.max_tip_rate_rad_s / sw
                w = [x * f for x in w]
            rows = self._rows
            ow = self._ow
            xdot = (v + [x * ow for x in w])[:rows]
            # J_u = J_nx dpsi/du (teleop.kinematics.jacobian_u), orientation rows weighted
            ju: list[list[float]] = [[] for _ in range(rows)]
            for t in range(self._n):
                delta = psi_e[2 * t + 1]
                phi = math.pi / 2 - psi_e[2 * t]
                jt, jd = jac[2 * t], jac[2 * t + 1]
                c, s = math.cos(delta), math.sin(delta)
                sp, cp = s / phi, c / phi
                for r in range(rows):
                    wr = 1.0 if r < 3 else ow
                    ju[r].append((-jt[r] * c - jd[r] * sp) * wr)
                    ju[r].append((-jt[r] * s + jd[r] * cp) * wr)
            du, _ = dls(np.array(ju), np.array(xdot), m.damping_m, m.singular_threshold_m)
            udot_des = du.tolist()
            # bend limits: clip the candidate
            u = self._u
            cand = [x + y * dt for x, y in zip(u, udot_des, strict=True)]
            clipped = False
            for t, lim in enumerate(self._bend_lim):
                phi = math.hypot(cand[2 * t], cand[2 * t + 1])
                if phi > lim:
                    f = lim / phi
                    cand[2 * t] *= f
                    cand[2 * t + 1] *= f
                    clipped = True
            if clipped:
                udot_des = [(x - y) / dt for x, y in zip(cand, u, strict=True)]
            q_cand = self._joint(cand)
            q_des = q_cand
            lo, hi = self._lo, self._hi
            bad = [i for i, x in enumerate(q_cand) if x < lo[i] or x > hi[i]]
            if bad:
                refusing["TELEOP_REFUSED_POSITION"] = f"actuator(s) {bad} at the position window"
                udot_des = [0.0] * nu
                q_des = None
            else:
                step = [x - y for x, y in zip(q_cand, self._q, strict=True)]
                inc = force_increasing(self._tau, step, self.cfg.safety.force_soft_limit_n)
                if inc:
                    refusing["TELEOP_REFUSED_FORCE"] = (
                        f"backbone(s) {inc} above the soft limit "
                        f"{self.cfg.safety.force_soft_limit_n:g} N; retreat only"
                    )
                    udot_des = [0.0] * nu
                    q_des = None
        out = self._limited_step(udot_des, dt, refusing, q_des)
        self._episodes(refusing, events)
        moving = any(abs(x) > 1e-9 for x in self._v)
        if out is None:
            return None
        if coupled or moving or self.state is State.HOLD:
            return np.array(out[0])  # HOLD at rest: keep the board on the held position
        return None  # at rest and not commanding: the board keeps its last setpoint

    def _joint(self, u: list[float]) -> list[float]:
        return [x + y for x, y in zip(self.kin.joint_list(self._psi(u)), self._q_off, strict=True)]

    def _limited_step(
        self,
        udot_des: list[float],
        dt: float,
        refusing: dict[str, str],
        q_des: list[float] | None = None,
    ) -> tuple[list[float], bool] | None:
        """Blend toward the desired rate within the velocity/acceleration limits."""
        q0, v0, u0, ud0 = self._q, self._v, self._u, self._udot
        if q_des is None:
            q_des = self._joint([x + y * dt for x, y in zip(u0, udot_des, strict=True)])
        beta = 1.0
        amax_dt, vmax = self._amax * dt, self._vmax
        for qd, q, v in zip(q_des, q0, v0, strict=True):
            vd = (qd - q) / dt
            dv = vd - v
            adv = abs(dv)
            if adv > 1e-15:
                beta = min(beta, amax_dt / adv)
            if abs(vd) > vmax and dv != 0.0:
                cross = (math.copysign(vmax, dv) - v) / dv
                beta = min(beta, min(max(cross, 0.0), 1.0))
        for _ in range(12):
            udot = [a + beta * (b - a) for a, b in zip(ud0, udot_des, strict=True)]
            u = [a + b * dt for a, b in zip(u0, udot, strict=True)]
            q = q_des if beta == 1.0 else self._joint(u)
            v = self._check(q, dt)
            if v is None:
                beta *= 0.5
                continue
            moved = q != q0
            self._v = v
            self._q, self._u, self._udot = q, u, udot
            return q, moved
        refusing["TELEOP_REFUSED_LIMITS"] = "no step within the actuator limits"
        return None

    def _check(self, q: list[float], dt: float) -> list[float] | None:
        """``actuation.limits.check_setpoints`` against the last setpoint (the same
        arithmetic on floats): the step's velocities, or None when it is refused (non-finite,
        outside the window, beyond the velocity or acceleration limit)."""
        lo, hi, vlim, alim = self._lim_lo, self._lim_hi, self._lim_v, self._lim_a
        out = []
        for i, (x, xp, vp) in enumerate(zip(q, self._q, self._v, strict=True)):
            if not (math.isfinite(x) and lo[i] <= x <= hi[i]):
                return None
            v = (x - xp) / dt
            if abs(v) > vlim or abs((v - vp) / dt) > alim:
                return None
            out.append(v)
        return out

    def _episodes(self, refusing: dict[str, str], events: list[tuple[str, str, str]]) -> None:
        """One event when a refusal starts and one when it ends (with its length)."""
        for code, text in refusing.items():
            if code not in self._refusing:
                events.append(("warn", code, f"command refused: {text}"))
                self._refusing[code] = 0
            self._refusing[code] += 1
            key = {"TELEOP_REFUSED_POSITION": "position", "TELEOP_REFUSED_FORCE": "force"}.get(
                code, "limits"
            )
            self.refused[key] += 1
        for code in [c for c in self._refusing if c not in refusing]:
            n = self._refusing.pop(code)
            events.append(("info", code, f"refusal ended after {n} cycle(s)"))

    # ------------------------------------------------------------------ feedback
    def _feedback(
        self, inp: ControlInput, coupled: bool, dt: float, latest: Any
    ) -> list[float] | None:
        f = self.cfg.feedback
        est = inp.estimate
        w: list[float] | None = None
        if est.valid and (coupled or self.state is State.ARMED):
            fs, ts, M = f.force_scale, f.torque_scale, self._M
            w = [fs * x for x in mat_t_vec(M, *est.force_n.tolist())]
            w += [ts * x for x in mat_t_vec(M, *est.torque_nm.tolist())]
        if w is not None and self.state is State.ARMED and f.tare_window_s > 0:
            # the wrench at rest before a press: the tare of the next engage (_tare)
            if self._rest is None:
                self._rest = w
            else:
                k = 1.0 - math.exp(-dt / f.tare_window_s)
                self._rest = [r + k * (x - r) for r, x in zip(self._rest, w, strict=True)]
        elif self.state is not State.ENGAGED:
            self._rest = None
        if w is not None and coupled:
            alpha = 1.0 - math.exp(-2.0 * math.pi * f.cutoff_hz * dt)
            self._filt = [
                y + alpha * (x - b - y) for x, b, y in zip(w, self._bias, self._filt, strict=True)
            ]
        else:
            self._filt = [0.0] * 6
        out = list(self._filt)
        for lo, cap in ((0, f.max_force_n), (3, f.max_torque_nm)):
            n = math.sqrt(out[lo] ** 2 + out[lo + 1] ** 2 + out[lo + 2] ** 2)
            if n > cap:
                k = cap / n
                out[lo : lo + 3] = [x * k for x in out[lo : lo + 3]]
        if latest is None or self.send is None or self.receiver.session is None:
            return None
        if self._fb_period_ns and inp.now_ns - self._fb_last_ns < self._fb_period_ns:
            return None
        self._fb_last_ns = inp.now_ns
        self._fb_seq += 1
        flags = (
            (FLAG_VALID if est.valid else 0)
            | (FLAG_COUPLED if coupled else 0)
            | (FLAG_FAULT if self.state is State.FAULT else 0)
        )
        data = encode_feedback(
            self.key,
            latest.cmd.session,
            self._fb_seq,
            self.realtime_ns(),
            latest.cmd.seq,
            int(self.state),
            flags,
            out,
        )
        self.send(data, latest.addr)
        self.feedback_sent += 1
        return out

    def _tare(self, coupled: bool) -> tuple[str, str, str]:
        """Tare the feedback at an engage (a deadman press from ARMED), as an F/T sensor is
        tared: the wrench estimated at rest while ARMED (a mean over ``tare_window_s``)
        reads zero until the next engage. Not at HOLD -> ENGAGED or a clutch release: the
        robot may be touching something then."""
        f = self.cfg.feedback
        rest = self._rest if f.tare_window_s > 0 else None
        self._bias = [0.0] * 6 if rest is None else list(rest)
        self.feedback_tare = np.array(self._bias)
        self._rest = None
        g = np.round(self.feedback_tare[:3] / G0 * 1e3, 2).tolist()
        why = "" if rest is not None else " (no valid estimate at rest: none subtracted)"
        return (
            "info",
            "TELEOP_TARE",
            f"feedback tared at engage: force {g} g, torque "
            f"{np.round(self.feedback_tare[3:] * 1e3, 3).tolist()} mN m subtracted{why}",
        )

    # ------------------------------------------------------------------ records
    def _transition_event(self, old: State, new: State, evs: list[Any]) -> tuple[str, str, str]:
        waits = {
            Event.TIMEOUT: "timeout (no fresh valid command for "
            f"{self.cfg.safety.command_timeout_s * 1e3:g} ms)",
            Event.LINK_LOST: "link_lost (no valid datagram for "
            f"{self.cfg.link.link_timeout_s:g} s, or the session replaced)",
        }
        why = ", ".join(waits.get(e, e.value) for e in evs)
        level = "info"
        if new is State.FAULT:
            level = "error"
            why = self.fault_reason or why
        elif new is State.HOLD or (old is State.ENGAGED and new is not State.HOLD):
            level = "warn"
        return (level, f"TELEOP_{new.name}", f"teleop {old.name} -> {new.name} ({why})")

    def _status(self, now: int, latest: Any, deadman: bool) -> TeleopStatus:
        c = self.receiver.counts
        return TeleopStatus(
            state=int(self.state),
            coupled=self._coupled,
            deadman=deadman,
            session=self.receiver.session or 0,
            command_seq=latest.cmd.seq if latest is not None else 0,
            command_age_ns=now - latest.recv_ns if latest is not None else -1,
            feedback_sent=self.feedback_sent,
            refused_position=self.refused["position"],
            refused_force=self.refused["force"],
            refused_limits=self.refused["limits"],
            **{k: c[k] for k in ("accepted", *DROP_CATEGORIES)},
        )

    def counters(self) -> dict[str, int]:
        """Link and refusal counters (``--stats-json``)."""
        return {**self.receiver.counts, **{f"refused_{k}": v for k, v in self.refused.items()}}


P = TypeVar("P", TeleopTarget, TeleopTip)


def _pose(cls: type[P], p: Vec3, r: Rot) -> P:
    w, x, y, z = rot_quat(r)
    return cls(list(p), [w, x, y, z])
