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

from continuum_wrench.actuation.limits import CommandLimits, MotionState, check_setpoints
from continuum_wrench.actuation.messages import SEQ_MODULUS
from continuum_wrench.constants import G0
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.motion import bend_vectors
from continuum_wrench.errors import CommandError
from continuum_wrench.logging.topics import (
    TeleopFeedback,
    TeleopStatus,
    TeleopTarget,
    TeleopTip,
    TopicRecord,
)
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.fastkin import FastKinematics
from continuum_wrench.teleop.kinematics import (
    bend_floor,
    dls,
    jacobian_u,
    matrix_to_quat,
    quat_to_matrix,
    rotation_exp,
    rotation_log,
)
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
    master_p: np.ndarray
    master_r: np.ndarray
    robot_p: np.ndarray
    robot_r: np.ndarray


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
        self._M = m.master_rotation()
        self._w = np.array([1.0, 1.0, 1.0] + [m.orientation_weight_m_per_rad] * 3)
        self._rows = 6 if m.orientation_weight_m_per_rad > 0 else 3
        self._bend_lim = np.array(
            [
                max(seg.bend_limit_rad - math.radians(m.bend_margin_deg), 0.0)
                for seg in model.segments
            ]
        )
        self._lo = np.asarray(limits.position_min_m) + m.position_margin_m
        self._hi = np.asarray(limits.position_max_m) - m.position_margin_m
        self._vmax = limits.velocity_max_m_s * m.limit_margin
        self._amax = limits.acceleration_max_m_s2 * m.limit_margin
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
        self._u = np.zeros((model.n_segments, 2))
        self._udot = np.zeros_like(self._u)
        self._delta = np.zeros(model.n_segments)
        self._q_off = np.zeros(model.n_joints)
        self._q = np.zeros(model.n_joints)
        self._v = np.zeros(model.n_joints)
        self._anchor: _Anchor | None = None
        self._target_p = np.zeros(3)
        self._target_r = np.eye(3)
        self._coupled = False
        self._last_now: int | None = None
        self._last_seq = -2
        self._refusing: dict[str, int] = {}
        # feedback
        self._filt = np.zeros(6)
        #: the tare subtracted from the feedback (master frame, scaled), set at each engage
        self.feedback_tare = np.zeros(6)
        self._bias = self.feedback_tare
        self._rest: np.ndarray | None = None  # mean wrench while ARMED (the next tare)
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
        self._hard_run = hard_limit_run(self._hard_run, inp.forces_n, hard)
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
        """The cycle's events through the transition table; the state before them."""
        evs = cycle_events(
            fault=fault,
            enabled=self.local_enable and inp.enabled and not inp.holding,
            link_lost=link_lost,
            fresh=fresh,
            deadman=deadman,
            previous_deadman=prev,
            reset=self._reset_request,
        )
        self._reset_request = False
        old = self.state
        self.state = run_events(old, evs)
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
            or (self.state in (State.DISABLED, State.ARMED) and not np.any(self._v))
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
        the target and tip records while ENGAGED or HOLD."""
        now = inp.now_ns
        period = self._ctl_period_ns
        if not (
            period == 0
            or self._last_motion_ns is None
            or now - self._last_motion_ns >= 0.9 * period
            or coupled != self._coupled
        ):
            return None
        mdt = dt
        if period and self._last_motion_ns is not None:
            mdt = min(max((now - self._last_motion_ns) * 1e-9, 1e-6), 0.05)
        self._last_motion_ns = now
        setpoints = None
        if self.state in _IDLE and not coupled and (not self._init or not np.any(self._v)):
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
            rm, pm, _ = self.kin.pose_and_jacobian(inp.estimate.psi, jacobian=False)
            records.append(
                (TeleopTarget.topic, _pose(TeleopTarget, self._target_p, self._target_r))
            )
            records.append((TeleopTip.topic, _pose(TeleopTip, pm, rm)))
        return setpoints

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
        psi_e = bend_floor(psi_c, math.radians(self.cfg.motion.min_bend_deg))
        rc, pc, jac = self.kin.pose_and_jacobian(psi_e, jacobian=coupled)
        if not np.array_equal(psi_e, psi_c):
            rc, pc, _ = self.kin.pose_and_jacobian(psi_c, jacobian=False)
        if coupled:
            assert latest is not None
            self._update_target(latest.cmd, pc, rc, mdt)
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
        self._u = bend_vectors(psi).copy()
        self._delta = psi[1::2].copy()
        self._q = np.asarray(inp.positions_m, dtype=float).copy()
        self._q_off = self._q - self.model.joint_values(psi)
        self._v = np.zeros_like(self._q)
        self._udot = np.zeros_like(self._u)
        self._anchor = None
        self._init = True
        r, p, _ = self.kin.pose_and_jacobian(self._psi(self._u), jacobian=False)
        self._target_p, self._target_r = p, r

    def _psi(self, u: np.ndarray) -> np.ndarray:
        """psi from bend vectors (``daq.motion.psi_from_bend_vectors`` for one configuration;
        a straight segment keeps its last bending plane)."""
        out = []
        for t, (ux, uy) in enumerate(u.tolist()):
            phi = math.hypot(ux, uy)
            if phi > 1e-12:
                self._delta[t] = math.atan2(uy, ux)
            out.append(math.pi / 2 - phi)
            out.append(float(self._delta[t]))
        return np.array(out)

    def _update_target(self, cmd: Any, pc: np.ndarray, rc: np.ndarray, dt: float) -> None:
        m = self.cfg.motion
        v = cmd.values
        if not self._coupled or self._anchor is None or self._anchor.mode != cmd.mode:
            mp = np.array(v[:3]) if cmd.mode == Mode.POSE else np.zeros(3)
            mr = quat_to_matrix(*v[3:7]) if cmd.mode == Mode.POSE else np.eye(3)
            self._anchor = _Anchor(cmd.mode, mp, mr, pc.copy(), rc.copy())
            self._target_p, self._target_r = pc.copy(), rc.copy()
        a = self._anchor
        if cmd.mode == Mode.POSE:
            dp = self._M @ (np.array(v[:3]) - a.master_p)
            dr = self._M @ rotation_log(quat_to_matrix(*v[3:7]) @ a.master_r.T)
            self._target_p = a.robot_p + m.position_scale * dp
            self._target_r = rotation_exp(m.rotation_scale * dr) @ a.robot_r
        else:
            self._target_p = self._target_p + m.position_scale * dt * (self._M @ np.array(v[:3]))
            w = m.rotation_scale * dt * (self._M @ np.array(v[3:6]))
            self._target_r = rotation_exp(w) @ self._target_r
            lead = self._target_p - pc
            d = float(np.linalg.norm(lead))
            if d > m.max_lead_m:
                self._target_p = pc + lead * (m.max_lead_m / d)
            e = rotation_log(self._target_r @ rc.T)
            ang = float(np.linalg.norm(e))
            if ang > 0.5:
                self._target_r = rotation_exp(e * (0.5 / ang)) @ rc

    def _motion(
        self,
        inp: ControlInput,
        coupled: bool,
        pc: np.ndarray,
        rc: np.ndarray,
        psi_e: np.ndarray,
        jac: np.ndarray | None,
        dt: float,
        events: list[tuple[str, str, str]],
    ) -> np.ndarray | None:
        m = self.cfg.motion
        refusing: dict[str, str] = {}
        udot_des = np.zeros_like(self._u)
        q_des = None  # joint values of the desired step, when computed
        if coupled:
            ep = self._target_p - pc
            er = rotation_log(self._target_r @ rc.T)
            v = m.gain_per_s * ep
            w = m.gain_per_s * er
            sv, sw = float(np.linalg.norm(v)), float(np.linalg.norm(w))
            if sv > m.max_tip_speed_m_s:
                v *= m.max_tip_speed_m_s / sv
            if sw > m.max_tip_rate_rad_s:
                w *= m.max_tip_rate_rad_s / sw
            assert jac is not None
            ju = jacobian_u(jac, psi_e)
            xdot = np.concatenate([v, w]) * self._w
            jw = ju * self._w[:, None]
            rows = self._rows
            du, _ = dls(jw[:rows], xdot[:rows], m.damping_m, m.singular_threshold_m)
            udot_des = du.reshape(self._u.shape)
            # bend limits: clip the candidate
            cand = self._u + udot_des * dt
            phi = np.hypot(cand[:, 0], cand[:, 1])
            over = phi > self._bend_lim
            if np.any(over):
                cand[over] *= (self._bend_lim[over] / phi[over])[:, None]
                udot_des = (cand - self._u) / dt
            q_cand = self._joint(cand)
            q_des = q_cand
            if np.any((q_cand < self._lo) | (q_cand > self._hi)):
                bad = np.flatnonzero((q_cand < self._lo) | (q_cand > self._hi)).tolist()
                refusing["TELEOP_REFUSED_POSITION"] = f"actuator(s) {bad} at the position window"
                udot_des[:] = 0.0
                q_des = None
            else:
                inc = force_increasing(
                    inp.forces_n, q_cand - self._q, self.cfg.safety.force_soft_limit_n
                )
                if inc:
                    refusing["TELEOP_REFUSED_FORCE"] = (
                        f"backbone(s) {inc} above the soft limit "
                        f"{self.cfg.safety.force_soft_limit_n:g} N; retreat only"
                    )
                    udot_des[:] = 0.0
                    q_des = None
        out = self._limited_step(udot_des, dt, refusing, q_des)
        self._episodes(refusing, events)
        moving = bool(np.any(np.abs(self._v) > 1e-9))
        if out is None:
            return None
        if coupled or moving or self.state is State.HOLD:
            return out[0]  # HOLD at rest: keep the board on the held position
        return None  # at rest and not commanding: the board keeps its last setpoint

    def _joint(self, u: np.ndarray) -> np.ndarray:
        return self.kin.joint_values(self._psi(u)) + self._q_off

    def _limited_step(
        self,
        udot_des: np.ndarray,
        dt: float,
        refusing: dict[str, str],
        q_des: np.ndarray | None = None,
    ) -> tuple[np.ndarray, bool] | None:
        """Blend toward the desired rate within the velocity/acceleration limits."""
        if q_des is None:
            q_des = self._joint(self._u + udot_des * dt)
        v_des = (q_des - self._q) / dt
        dv = v_des - self._v
        beta = 1.0
        adv = np.abs(dv)
        big = adv > 1e-15
        if np.any(big):
            beta = min(beta, float(np.min(self._amax * dt / adv[big])))
        fast = np.abs(v_des) > self._vmax
        if np.any(fast):
            lim = np.sign(dv[fast]) * self._vmax
            cross = (lim - self._v[fast]) / dv[fast]
            beta = min(beta, float(np.min(np.clip(cross, 0.0, 1.0))))
        prev = MotionState(tuple(self._q.tolist()), tuple(self._v.tolist()))
        for _ in range(12):
            udot = self._udot + beta * (udot_des - self._udot)
            u = self._u + udot * dt
            q = q_des if beta == 1.0 else self._joint(u)
            try:
                check_setpoints(self.limits, q, prev, dt)
            except CommandError:
                beta *= 0.5
                continue
            moved = bool(np.any(q != self._q))
            self._v = (q - self._q) / dt
            self._q, self._u, self._udot = q, u, udot
            return q, moved
        refusing["TELEOP_REFUSED_LIMITS"] = "no step within the actuator limits"
        return None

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
    ) -> np.ndarray | None:
        f = self.cfg.feedback
        est = inp.estimate
        if est.valid and (coupled or self.state is State.ARMED):
            w = np.concatenate(
                [
                    f.force_scale * (self._M.T @ est.force_n),
                    f.torque_scale * (self._M.T @ est.torque_nm),
                ]
            )
        else:
            w = None
        if w is not None and self.state is State.ARMED and f.tare_window_s > 0:
            # the wrench at rest before a press: the tare of the next engage (_tare)
            if self._rest is None:
                self._rest = w.copy()
            else:
                self._rest = self._rest + (1.0 - math.exp(-dt / f.tare_window_s)) * (w - self._rest)
        elif self.state is not State.ENGAGED:
            self._rest = None
        if w is not None and coupled:
            alpha = 1.0 - math.exp(-2.0 * math.pi * f.cutoff_hz * dt)
            self._filt = self._filt + alpha * (w - self._bias - self._filt)
        else:
            self._filt = np.zeros(6)
        out = self._filt.copy()
        for sl, cap in ((slice(0, 3), f.max_force_n), (slice(3, 6), f.max_torque_nm)):
            n = float(np.linalg.norm(out[sl]))
            if n > cap:
                out[sl] *= cap / n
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
            out.tolist(),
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
        self._bias = self.feedback_tare = np.zeros(6) if rest is None else rest.copy()
        self._rest = None
        g = np.round(self._bias[:3] / G0 * 1e3, 2).tolist()
        why = "" if rest is not None else " (no valid estimate at rest: none subtracted)"
        return (
            "info",
            "TELEOP_TARE",
            f"feedback tared at engage: force {g} g, torque "
            f"{np.round(self._bias[3:] * 1e3, 3).tolist()} mN m subtracted{why}",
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


def _pose(cls: type[P], p: np.ndarray, r: np.ndarray) -> P:
    w, x, y, z = matrix_to_quat(r)
    return cls([float(v) for v in p], [w, x, y, z])
