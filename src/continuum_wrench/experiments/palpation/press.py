"""The press controller: one palpation point on the service's control hook (package doc,
execution steps 1-3 and safety), and the free-space path streamer between points.
"""

from __future__ import annotations

import bisect
import collections
import math
from typing import Any

import numpy as np

from continuum_wrench.constants import G0
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.motion import minimum_jerk
from continuum_wrench.errors import BadValueError
from continuum_wrench.experiments.palpation.plan import FAR_LEAD_M, PalpationPlan, PointPlan
from continuum_wrench.experiments.session import (
    SETTLED_M,
)

__all__ = ["PressController"]

#: a force limit fault needs this many valid samples in a row over it (as the teleop
#: controller's hard limit: one sample is not a force)
FORCE_LIMIT_SAMPLES = 3
#: pressing, the lead follows the stiffness seen (once STIFFNESS_LEAD_MIN_M past contact)
STIFFNESS_LEAD_MIN_M = 0.05e-3
PRESS_LEAD_MIN_M = 0.02e-3
#: contact: this many samples in a row over the threshold; the threshold is at least this
#: many standard deviations of the tare window's normal force
CONTACT_SAMPLES = 5
CONTACT_SIGMAS = 4.0
#: the moving baseline: the normal force over the last BASELINE_SAMPLES samples of the
#: approach outside the near zone, once the tip moved BASELINE_SETTLE_M (the backbone
#: friction turns with the motion: about 1 gram-force against the tare at rest); at least
#: BASELINE_MIN_SAMPLES of them, or the tare stays the reference
BASELINE_SAMPLES = 200
BASELINE_MIN_SAMPLES = 50
BASELINE_SETTLE_M = 0.3e-3
FRICTION_ALLOWANCE_N = 3e-3 * G0
#: window A at least this far past contact; d_B - d_A at least MIN_BASELINE_M
FIRST_WINDOW_M = 0.05e-3
MIN_BASELINE_M = 0.1e-3
#: the retract speeds up to the path speed this far outside the contact point
RETRACT_CLEAR_M = 0.3e-3
#: tip acceleration of the line moves (m/s^2), and the longest time step one control cycle
#: may advance the command by (a stalled loop must not make the command jump)
LINE_ACCELERATION_M_S2 = 0.05
MAX_STEP_S = 0.02
#: samples to wait for the actuators to reach a hold before windowing anyway (an event)
ARRIVE_MAX_SAMPLES = 3000
#: a command the samples do not follow (the tip moves less than STALL_TRAVEL_M while not
#: at the setpoints) for this many samples is a fault
STALL_SAMPLES = 10_000
STALL_TRAVEL_M = 1e-6
#: invalid estimates in a row during the approach before the point is given up
INVALID_MAX_SAMPLES = 50


# ---------------------------------------------------------------------- execution
class _Stream:
    """Controller: streams joint setpoints along waypoints (quintic timing) in free space."""

    def __init__(self, q_path: np.ndarray, duration_s: float, start_q: np.ndarray) -> None:
        self.q = np.asarray(q_path, float)
        self.offset = np.asarray(start_q, float) - self.q[0]
        self.duration_ns = max(int(duration_s * 1e9), 1)
        self.t0: int | None = None
        self.t_ns = 0
        self._last_ns = 0
        self.done = False
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.q, axis=0), axis=1))])
        self.s = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(s))

    def step(self, inp: ControlInput) -> ControlOutput:
        # the path's own time advances with the loop clock, at most MAX_STEP_S a cycle:
        # after a stall of the host the path resumes where it was instead of jumping ahead
        # (past the board's following-error limit)
        if self.t0 is None:
            self.t0, self.t_ns = inp.now_ns, 0
        else:
            self.t_ns += min(inp.now_ns - self._last_ns, int(MAX_STEP_S * 1e9))
        self._last_ns = inp.now_ns
        tau = min(1.0, self.t_ns / self.duration_ns)
        u = minimum_jerk(tau)
        q = np.array([np.interp(u, self.s, self.q[:, j]) for j in range(self.q.shape[1])])
        q = q + (1.0 - u) * self.offset
        self.done = tau >= 1.0
        return ControlOutput(setpoints_m=q)


class _Window:
    """Means over processed samples (the controller's own window: the samples' order)."""

    def __init__(self, normal: np.ndarray) -> None:
        self.normal = normal
        self.n = 0
        self.force = np.zeros(3)
        self.psi: np.ndarray | None = None
        self.chi = 0.0
        self.bound = 0.0
        self.valid = 0
        self.fn_sum = 0.0
        self.fn_sq = 0.0

    def add(self, est: Any) -> None:
        f = np.asarray(est.force_n, float)
        fn = float(f @ self.normal)
        self.n += 1
        self.force += f
        self.psi = np.array(est.psi, float) if self.psi is None else self.psi + est.psi
        self.chi += est.chi
        self.bound += est.force_bound_n
        self.valid += bool(est.valid)
        self.fn_sum += fn
        self.fn_sq += fn * fn

    def result(self) -> dict[str, Any]:
        n = max(self.n, 1)
        mean = self.fn_sum / n
        var = max(self.fn_sq / n - mean * mean, 0.0) * n / max(n - 1, 1)
        assert self.psi is not None
        return {
            "n": self.n,
            "force_n": self.force / n,
            "psi": self.psi / n,
            "chi": self.chi / n,
            "force_bound_n": self.bound / n,
            "valid_fraction": self.valid / n,
            "fn_std_n": math.sqrt(var),
        }


class PressController:
    """One palpation point on the service's control hook (package doc, steps 1-3).

    Everything is decided from the sample being processed: its actuator positions give
    the tip's travel s along the approach line (the planned polyline), its estimate the
    normal force. The command moves along the line at most ``lead`` ahead of that s while
    it approaches or presses, so the tip can never be much deeper than the samples show,
    however far the loop runs behind them. ``finished`` when the probe is back at the
    standoff pose, or at a fault (then the service holds motion).

    The line is the joint-space polyline through the planned configurations (``q_line``,
    one per entry of ``pp.line_s``; the first is replaced by ``q_start``, the setpoints
    the probe stands at). A sample's positions are placed on it by their projection on
    the chord from the first to the last vertex (the planner checked that it advances).
    """

    def __init__(
        self, plan: PalpationPlan, pp: PointPlan, q_start: np.ndarray, q_line: np.ndarray
    ) -> None:
        assert pp.line_s is not None
        self.plan, self.point = plan, pp
        q = np.array(q_line, float)
        q[0] = np.asarray(q_start, float)
        self.q_line = q
        self.q0 = q[0].copy()
        chord = q[-1] - q[0]
        self._w = chord / float(chord @ chord)  # projection of positions on the chord
        t = (q - q[0]) @ self._w
        if not np.all(np.diff(t) > 0):
            raise BadValueError(f"point {pp.index}: the approach line does not advance")
        self._t_list = [float(v) for v in t]
        self._s_list = [float(v) for v in pp.line_s]
        self.s_start, self.s_end = self._s_list[0], self._s_list[-1]
        self.normal = np.asarray(pp.normal, float)
        self.n_settle = plan.samples(plan.settle_s) if plan.settle_s > 0 else 0
        self.n_window = plan.samples(plan.window_s)
        self.phase = "tare"
        self.s_cmd = self.s_start  # the command's tip travel
        self.q_cmd = self.q0.copy()  # its setpoints
        self.s_target = self.s_start
        self.speed = 0.0
        self._last_ns: int | None = None
        self._win: _Window | None = None
        self._settle_left = 0
        self._waited = 0
        self._invalid_run = 0
        self._progress_s, self._stalled = self.s_start, 0
        self._over = 0  # samples in a row over the force limit
        self._run: list[tuple[float, np.ndarray, int, float]] = []
        self.f_tare: np.ndarray | None = None
        #: the moving baseline's normal force against the tare (0 until it is taken)
        self.baseline_offset_n = 0.0
        self.baseline: dict[str, Any] | None = None
        self._moving: collections.deque[float] = collections.deque(maxlen=BASELINE_SAMPLES)
        self._moving_sum = 0.0
        self._baseline_done = False
        self.threshold_n = plan.contact_force_n
        self.tare: dict[str, Any] | None = None
        #: (s, psi, seq, normal force) of the first sample of the contact run
        self.contact: tuple[float, np.ndarray, int, float] | None = None
        self.windows: dict[str, dict[str, Any]] = {}
        self.max_depth_m = -math.inf  # past contact, from the samples
        self.max_force_n = -math.inf  # normal force above the tare
        self.max_lag_s = 0.0  # loop clock - sample arrival, the largest seen
        self.samples = 0
        self.fault: tuple[str, str] | None = None
        self.status = ""  # "", "no_contact", "invalid"
        self.note = ""
        self.finished = False

    # ---------------------------------------------------------------- the line
    # (scalar Python arithmetic: the controller runs in the loop, once per sample)
    def q_of(self, s: float) -> np.ndarray:
        """Setpoints at tip travel s: linear between the polyline's vertices."""
        s_tab = self._s_list
        if s <= s_tab[0]:
            return self.q_line[0].copy()
        if s >= s_tab[-1]:
            return self.q_line[-1].copy()
        i = min(bisect.bisect_right(s_tab, s) - 1, len(s_tab) - 2)
        f = (s - s_tab[i]) / (s_tab[i + 1] - s_tab[i])
        return self.q_line[i] + f * (self.q_line[i + 1] - self.q_line[i])

    def observed_s(self, positions_m: np.ndarray) -> float:
        """The tip travel of actuator positions on (or near) the line."""
        t = float(np.dot(np.asarray(positions_m, float) - self.q0, self._w))
        t_tab, s_tab = self._t_list, self._s_list
        if t <= t_tab[0]:
            return s_tab[0] + (t - t_tab[0]) * (s_tab[1] - s_tab[0]) / (t_tab[1] - t_tab[0])
        if t >= t_tab[-1]:
            return s_tab[-1]
        i = min(bisect.bisect_right(t_tab, t) - 1, len(t_tab) - 2)
        f = (t - t_tab[i]) / (t_tab[i + 1] - t_tab[i])
        return s_tab[i] + f * (s_tab[i + 1] - s_tab[i])

    def lead(self, s_obs: float, fn: float = 0.0) -> float:
        """How far the command may be ahead of the processed sample's tip: before contact
        the near lead close to the registered surface, more (up to FAR_LEAD_M) farther out;
        pressing, as far as the stiffness seen so far says the force stays under half the
        way left to the force limit (at least PRESS_LEAD_MIN_M: a lagging loop then stops
        the press near the limit, not k x lag x speed past it)."""
        near = self.plan.near_lead_m
        if self.contact is None:
            return min(max(near, -s_obs - self.plan.registration_tolerance_m), FAR_LEAD_M)
        d = s_obs - self.contact[0]
        if d < STIFFNESS_LEAD_MIN_M:
            return near
        k = max((fn - self.contact[3]) / d, 1e-9)
        return max(PRESS_LEAD_MIN_M, 0.5 * (self.plan.force_limit_n - fn) / k)

    # ---------------------------------------------------------------- the cycle
    def step(self, inp: ControlInput) -> ControlOutput:
        if self.finished:
            return ControlOutput(setpoints_m=self.q_cmd)
        self.samples += 1
        self.max_lag_s = max(self.max_lag_s, (inp.now_ns - inp.stamp_ns) * 1e-9)
        est = inp.estimate
        s_obs = self.observed_s(inp.positions_m)
        arrived = float(np.abs(inp.positions_m - self.q_cmd).max()) <= SETTLED_M
        events: list[tuple[str, str, str]] = []
        if self.f_tare is not None:
            fn = float(np.dot(np.asarray(est.force_n) - self.f_tare, self.normal))
            fn -= self.baseline_offset_n
            if est.valid:
                self.max_force_n = max(self.max_force_n, fn)
            depth = s_obs - self.contact[0] if self.contact is not None else math.nan
            if self.contact is not None:
                self.max_depth_m = max(self.max_depth_m, depth)
            over = fn > self.plan.force_limit_n and bool(est.valid)
            self._over = self._over + 1 if over else 0
            if self._over >= FORCE_LIMIT_SAMPLES:
                return self._fail(
                    "PALPATE_FORCE_LIMIT",
                    f"normal force {fn / G0 * 1e3:.1f} g exceeds force_limit_g "
                    f"{self.plan.force_limit_n / G0 * 1e3:g} g "
                    f"({self._depth_text(depth)})",
                )
            if depth > self.plan.depth_limit_m:
                return self._fail(
                    "PALPATE_OVERSHOOT",
                    f"tip {depth * 1e3:.3f} mm past contact exceeds the depth limit "
                    f"{self.plan.depth_limit_m * 1e3:.3f} mm (depth_m "
                    f"{self.plan.depth_m * 1e3:g} + depth_tolerance_m "
                    f"{self.plan.depth_tolerance_m * 1e3:g} mm)",
                )
        else:
            fn, depth = 0.0, math.nan
        ph = self.phase
        if arrived or abs(s_obs - self._progress_s) > STALL_TRAVEL_M:
            self._progress_s, self._stalled = s_obs, 0
        else:
            self._stalled += 1
            if self._stalled > STALL_SAMPLES:
                return self._fail(
                    "PALPATE_STALLED",
                    f"the actuators did not follow the setpoints for {self._stalled} samples "
                    f"(tip {s_obs * 1e3:+.3f} mm from the registered surface, command "
                    f"{self.s_cmd * 1e3:+.3f} mm; {self._depth_text(depth)})",
                )
        if ph == "tare":
            w = self._collect(arrived, est, events)
            if w is not None:
                self._tared(w, events)
        elif ph == "approach":
            self._approach(inp, est, fn, s_obs, arrived, events)
        elif ph in ("first", "press"):
            if not est.valid:  # pressing blind: stand still, and give up if it lasts
                self._invalid_run += 1
                if self._invalid_run > INVALID_MAX_SAMPLES:
                    self._give_up("invalid", "the estimate became invalid while pressing")
                return ControlOutput(setpoints_m=self.q_cmd, events=events)
            self._invalid_run = 0
            if self.s_cmd >= self.s_target:
                w = self._collect(arrived, est, events)
                if w is not None:
                    self._windowed(w, events)
        elif ph == "retract" and self.s_cmd <= self.s_start and arrived:
            self.finished = True
        if not self.finished:
            self._advance(inp.now_ns, s_obs, fn)
        return ControlOutput(setpoints_m=self.q_cmd, events=events)

    def _depth_text(self, depth: float) -> str:
        lim = f"limit {self.plan.depth_limit_m * 1e3:.3f} mm"
        if math.isnan(depth):
            return f"before contact; depth {lim}"
        return f"tip {depth * 1e3:.3f} mm past contact, {lim}"

    def _fail(self, code: str, text: str) -> ControlOutput:
        self.fault = (code, f"point {self.point.index}: {text}")
        self.finished = True
        return ControlOutput(setpoints_m=self.q_cmd, fault=self.fault)

    def _collect(
        self, arrived: bool, est: Any, events: list[tuple[str, str, str]]
    ) -> dict[str, Any] | None:
        """Wait for the actuators at the hold, settle, average; the window when complete."""
        if self._win is None:
            if not arrived:
                self._waited += 1
                if self._waited < ARRIVE_MAX_SAMPLES:
                    return None
                events.append(
                    (
                        "warn",
                        "NOT_ARRIVED",
                        f"point {self.point.index}: actuators not within "
                        f"{SETTLED_M * 1e6:.1f} um of the setpoints after {self._waited} samples",
                    )
                )
            self._win = _Window(self.normal)
            self._settle_left = self.n_settle
            self._waited = 0
        if self._settle_left > 0:
            self._settle_left -= 1
            return None
        self._win.add(est)
        if self._win.n < self.n_window:
            return None
        w = self._win.result()
        self._win = None
        return w

    def _tared(self, w: dict[str, Any], events: list[tuple[str, str, str]]) -> None:
        self.tare = w
        self.f_tare = w["force_n"]
        self.threshold_n = max(self.plan.contact_force_n, CONTACT_SIGMAS * w["fn_std_n"])
        events.append(
            (
                "info",
                "PALPATE_TARE",
                f"point {self.point.index}: baseline over {w['n']} samples, normal-force noise "
                f"{w['fn_std_n'] / G0 * 1e3:.2f} g, contact threshold "
                f"{self.threshold_n / G0 * 1e3:.2f} g",
            )
        )
        if w["valid_fraction"] < 1.0:
            self._give_up("invalid", "the estimate is invalid at the standoff pose")
            return
        self.phase, self.s_target = "approach", self.s_end

    def _give_up(self, status: str, note: str) -> None:
        self.status, self.note = status, note
        self.phase, self.s_target = "retract", self.s_start

    def _approach(
        self,
        inp: ControlInput,
        est: Any,
        fn: float,
        s_obs: float,
        arrived: bool,
        events: list[tuple[str, str, str]],
    ) -> None:
        if not est.valid:
            self._invalid_run += 1
            self.s_target = self.s_cmd  # do not move on a reading that cannot be trusted
            if self._invalid_run > INVALID_MAX_SAMPLES:
                self._give_up("invalid", "the estimate became invalid during the approach")
            return
        self._invalid_run = 0
        self.s_target = self.s_end
        if not self._baseline_done:
            if s_obs > -self.plan.registration_tolerance_m:
                self._take_baseline(events)
            elif s_obs >= self.s_start + BASELINE_SETTLE_M:
                if len(self._moving) == self._moving.maxlen:
                    self._moving_sum -= self._moving[0]
                self._moving.append(fn)
                self._moving_sum += fn
        ref, thr = self._reference(s_obs)
        if fn - ref > thr:
            self._run.append((s_obs, np.array(est.psi, float), inp.seq, fn))
        else:
            self._run.clear()
        if len(self._run) >= CONTACT_SAMPLES:
            self.contact = self._run[0]
            s_c = self.contact[0]
            self.max_depth_m = s_obs - s_c
            self.phase, self.s_target = "first", max(self.s_cmd, s_c + FIRST_WINDOW_M)
            events.append(
                (
                    "info",
                    "PALPATE_CONTACT",
                    f"point {self.point.index}: contact at {s_c * 1e3:+.3f} mm from the "
                    f"registered surface (seq {self.contact[2]}), command "
                    f"{(self.s_cmd - s_c) * 1e3:.3f} mm past it, loop "
                    f"{(inp.now_ns - inp.stamp_ns) * 1e-6:.0f} ms behind the sample",
                )
            )
        elif self.s_cmd >= self.s_end and arrived:
            self._give_up("no_contact", "no contact within the approach limit")

    def _reference(self, s_obs: float) -> tuple[float, float]:
        """(reference normal force, threshold) for contact: the moving baseline once taken;
        before, the running mean of its samples once there are enough. Outside the near
        zone until then (the first BASELINE_SETTLE_M of travel and BASELINE_MIN_SAMPLES
        more) none is taken: the backbones break away from stiction and the moving force
        differs from the tare by up to 5 gram-force at some poses (a tissue that near is a
        registration error, and the force limit guards). Inside the zone without a
        baseline (a short approach): the tare, FRICTION_ALLOWANCE_N more while settling."""
        if self.baseline is not None:
            return 0.0, self.threshold_n
        settling = s_obs < self.s_start + BASELINE_SETTLE_M
        running = not self._baseline_done and len(self._moving) >= BASELINE_MIN_SAMPLES
        if running:
            return self._moving_sum / len(self._moving), self.threshold_n
        if not self._baseline_done and s_obs < -self.plan.registration_tolerance_m:
            return 0.0, math.inf  # breaking away (the force limit still guards)
        if self._baseline_done and not settling:
            return 0.0, self.threshold_n  # no baseline (a short approach): the tare's
        return 0.0, self.threshold_n + FRICTION_ALLOWANCE_N

    def _take_baseline(self, events: list[tuple[str, str, str]]) -> None:
        """Entering the near zone: the moving baseline replaces the tare's (package doc)."""
        self._baseline_done = True
        if len(self._moving) < BASELINE_MIN_SAMPLES:
            return
        v = np.array(self._moving)
        self.baseline_offset_n = float(v.mean())
        std = float(v.std(ddof=1))
        self.baseline = {"n": len(v), "offset_n": self.baseline_offset_n, "fn_std_n": std}
        self.threshold_n = max(self.plan.contact_force_n, CONTACT_SIGMAS * std)
        self._run.clear()
        events.append(
            (
                "info",
                "PALPATE_BASELINE",
                f"point {self.point.index}: moving baseline over {len(v)} samples "
                f"{self.baseline_offset_n / G0 * 1e3:+.2f} g from the tare, noise "
                f"{std / G0 * 1e3:.2f} g, contact threshold {self.threshold_n / G0 * 1e3:.2f} g",
            )
        )

    def _windowed(self, w: dict[str, Any], events: list[tuple[str, str, str]]) -> None:
        assert self.contact is not None
        if self.phase == "first":
            self.windows["a"] = w
            s_b = self.contact[0] + self.plan.depth_m
            self.phase, self.s_target = "press", max(self.s_cmd, s_b)
            return
        self.windows["b"] = w
        self.phase, self.s_target = "retract", self.s_start

    def _advance(self, now_ns: int, s_obs: float, fn: float) -> None:
        """Move the command toward the phase's target along the line (speed, lead)."""
        dt = 0.0 if self._last_ns is None else min((now_ns - self._last_ns) * 1e-9, MAX_STEP_S)
        self._last_ns = now_ns
        s_cmd, s_tgt = self.s_cmd, self.s_target
        if s_tgt == s_cmd:
            self.speed = 0.0
            return
        if self.phase == "tare" or dt <= 0.0:
            return
        inward = s_tgt > s_cmd
        plan = self.plan
        if inward:
            near = s_cmd >= -plan.registration_tolerance_m or self.contact is not None
            v_max = plan.press_speed_m_s if near else plan.approach_speed_m_s
        elif self.contact is None or s_cmd < self.contact[0] - RETRACT_CLEAR_M:
            v_max = max(plan.approach_speed_m_s, plan.path_speed_m_s)  # off the tissue
        else:
            v_max = plan.approach_speed_m_s
        self.speed = min(v_max, self.speed + LINE_ACCELERATION_M_S2 * dt)
        if inward:
            s_new = min(s_cmd + self.speed * dt, s_tgt)
            # never more than the lead ahead of what the samples show (so never past the
            # near zone's edge by more than the near lead before they show the tip there)
            s_new = max(min(s_new, s_obs + self.lead(s_obs, fn)), s_cmd)
        else:
            s_new = max(s_cmd - self.speed * dt, s_tgt)
        self.speed = min(self.speed, abs(s_new - s_cmd) / dt + LINE_ACCELERATION_M_S2 * dt)
        if s_new != s_cmd:
            self.s_cmd = s_new
            self.q_cmd = self.q_of(s_new)
