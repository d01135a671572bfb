"""Configuration-space moves: smooth trajectories converted to actuator setpoints (pure).

A move from psi_0 to psi_1 interpolates each segment's *bend vector*
u_t = phi_t (cos delta_t, sin delta_t) (phi_t = theta_0 - theta_tL, the bend) with the
quintic minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: position, velocity and
acceleration are continuous, start and end at rest, and the path passes smoothly through
straight segments, where delta is undefined. With the ideal joint map (eq. 2) the joint
values are linear in u, so every actuator moves along a straight line with peak velocity
1.875 |dq| / T and peak acceleration 5.7735 |dq| / T^2; the duration is the smallest that
respects the configured limits (or the one asked for, if longer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import CommandError, InputError

__all__ = [
    "LINE_CHECK_POINTS",
    "LINE_TOLERANCE_M",
    "PEAK_ACCELERATION",
    "PEAK_VELOCITY",
    "Trajectory",
    "bend_vectors",
    "minimum_jerk",
    "minimum_jerk_at",
    "plan_move",
    "psi_from_bend_vectors",
    "quintic",
]

Array = NDArray[np.float64]

PEAK_VELOCITY = 1.875  # max ds/dtau of the quintic
PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)  # max d2s/dtau2 of the quintic (5.7735)
#: a trajectory checks its joint path for linearity in s at this many points, to this
#: tolerance (round-off: 1e-18 m measured on Table II moves); a map that bends the path
#: (a calibration-corrected one) is evaluated at every call instead
LINE_CHECK_POINTS = 33
LINE_TOLERANCE_M = 1e-12


def bend_vectors(psi: Array) -> Array:
    """(..., n, 2) bend vectors u_t = phi_t (cos delta_t, sin delta_t)."""
    phi = np.pi / 2 - psi[..., 0::2]
    d = psi[..., 1::2]
    return np.stack([phi * np.cos(d), phi * np.sin(d)], axis=-1)


def psi_from_bend_vectors(u: Array, delta_hint: Array) -> Array:
    """Inverse of :func:`bend_vectors`; straight segments keep ``delta_hint``."""
    phi = np.hypot(u[..., 0], u[..., 1])
    delta = np.where(phi > 1e-12, np.arctan2(u[..., 1], u[..., 0]), delta_hint)
    out = np.empty((*u.shape[:-2], 2 * u.shape[-2]))
    out[..., 0::2] = np.pi / 2 - phi
    out[..., 1::2] = delta
    return out


def minimum_jerk(tau: Any) -> Any:
    """The minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau in [0, 1].

    The one place this polynomial is written: moves, teleop's scripted lines and the
    palpation stream all time their paths with it. Scalar math on a float (it runs once
    per loop cycle), elementwise on an array.
    """
    # the cube by the C library's pow, as Python's ** on a float: numpy's power on float64
    # arrays is not that pow from numpy 2.4 on (an ulp apart in 5 % of taus), float_power is
    cube = np.float_power(tau, 3) if isinstance(tau, np.ndarray) else tau**3
    return cube * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def minimum_jerk_at(t_s: float, duration_s: float) -> float:
    """s(t / T) of :func:`minimum_jerk`, held at the ends (1 for a move of no duration)."""
    tau = min(max(t_s / duration_s, 0.0), 1.0) if duration_s > 0 else 1.0
    return minimum_jerk(tau)


def quintic(tau: Array | float) -> tuple[Array, Array, Array]:
    """s, ds/dtau, d2s/dtau2 of the minimum-jerk profile, tau clipped to [0, 1]."""
    t = np.clip(tau, 0.0, 1.0)
    s = minimum_jerk(t)
    ds = 30 * t**2 * (1 - t) ** 2
    dds = 60 * t * (1 - t) * (1 - 2 * t)
    return s, ds, dds


@dataclass(frozen=True)
class Trajectory:
    """A planned move; :meth:`at` gives the configuration and actuator setpoints."""

    model: Any  # estimation.RobotModel (kept untyped: daq composes the layers)
    psi_start: Array
    psi_goal: Array
    duration_s: float
    #: actuator positions at the start minus joint_values(psi_start) (backlash, common
    #: mode): faded out along the move so that the first setpoint is where the actuators are
    q_offset: Array | None = None

    #: (q_start, q_goal - q_start) when the joint map is linear in the bend vectors along
    #: this path (the ideal and coupled maps, eqs. 2/10, are): q(t) is then exactly
    #: q_start + s(t) (q_goal - q_start), with no joint map per call (set in __post_init__)
    _line: tuple[Array, Array] | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        s = np.linspace(0.0, 1.0, LINE_CHECK_POINTS)
        q = self.model.joint_values(self._psi_path(s))
        dq = q[-1] - q[0]
        if np.max(np.abs(q - (q[0] + s[:, None] * dq))) <= LINE_TOLERANCE_M:
            object.__setattr__(self, "_line", (q[0], dq))

    def _psi_path(self, s: Array) -> Array:
        """Configurations (len(s), 2n) at path parameters s in [0, 1]."""
        u0, u1 = bend_vectors(self.psi_start), bend_vectors(self.psi_goal)
        u = u0 + s[:, None, None] * (u1 - u0)
        return psi_from_bend_vectors(u, np.broadcast_to(self.psi_goal[1::2], u.shape[:-1]))

    def _s(self, t_s: float) -> float:
        """The quintic s(t / T) (scalar math: this runs once per loop cycle in a move)."""
        return minimum_jerk_at(t_s, self.duration_s)

    def psi_at(self, t_s: float) -> Array:
        """Configuration at time t_s after the start (held at the ends)."""
        return self._psi_path(np.array([self._s(t_s)]))[0]

    def setpoints_at(self, t_s: float) -> Array:
        """Actuator setpoints q (3n,) in metres at time t_s (eq. 10 joint map)."""
        s = self._s(t_s)
        if self._line is not None:
            q0, dq = self._line
            q = q0 + s * dq
        else:
            q = self.model.joint_values(self.psi_at(t_s))
        if self.q_offset is not None:
            q = q + (1.0 - s) * self.q_offset
        return q

    def done(self, t_s: float) -> bool:
        return t_s >= self.duration_s


def plan_move(
    model: Any,
    psi_start: Array,
    psi_goal: Array,
    velocity_max_m_s: float,
    acceleration_max_m_s2: float,
    duration_s: float | None = None,
    margin: float = 0.8,
    *,
    speed_m_s: float | None = None,
    position_limits: Any = None,
    q_offset: Array | None = None,
) -> Trajectory:
    """Plan a move that keeps every actuator within ``margin`` of the velocity and
    acceleration limits; a requested ``duration_s`` that is too short is refused.

    ``speed_m_s`` instead of a duration: the peak actuator speed of the move (at most
    ``margin`` x the velocity limit). The goal must lie within every segment's bend limit
    (``check_psi``; the bend-vector path stays within it on the way). With
    ``position_limits`` (``actuation.limits.CommandLimits``) every actuator's path, plus the
    faded ``q_offset``, must stay inside its position window; CommandError otherwise.
    """
    if duration_s is not None and speed_m_s is not None:
        raise InputError("give a move duration or a speed, not both")
    a = model.check_psi(psi_start)
    b = model.check_psi(psi_goal)
    if a.shape != b.shape or a.ndim != 1:
        raise InputError("plan_move takes one start and one goal configuration")
    # sample the joint path to find the largest actuator excursion per unit of s
    s = np.linspace(0.0, 1.0, 101)
    u0, u1 = bend_vectors(a), bend_vectors(b)
    path_u = u0 + s[:, None, None] * (u1 - u0)
    path_psi = psi_from_bend_vectors(path_u, np.broadcast_to(b[1::2], path_u.shape[:-1]))
    q = model.joint_values(path_psi)  # (101, 3n)
    dq_ds = np.max(np.abs(np.diff(q, axis=0)), axis=0) / np.diff(s)[0]  # per actuator
    worst = float(np.max(dq_ds)) if dq_ds.size else 0.0
    t_v = PEAK_VELOCITY * worst / (margin * velocity_max_m_s)
    t_a = math.sqrt(PEAK_ACCELERATION * worst / (margin * acceleration_max_m_s2))
    t_min = max(t_v, t_a)
    if position_limits is not None:
        _check_window(q, s, position_limits, q_offset)
    if speed_m_s is not None:
        if not (math.isfinite(speed_m_s) and speed_m_s > 0):
            raise InputError(f"speed must be a positive number of m/s: {speed_m_s}")
        if speed_m_s > margin * velocity_max_m_s * (1 + 1e-9):
            raise CommandError(
                f"a peak actuator speed of {speed_m_s:g} m/s exceeds {margin:g} x the velocity "
                f"limit ({margin * velocity_max_m_s:g} m/s)"
            )
        t_min = max(PEAK_VELOCITY * worst / speed_m_s, t_a)
    if duration_s is None:
        duration = max(t_min, 0.05 if worst > 0 else 0.0)
    else:
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise InputError(f"duration must be a non-negative number of seconds: {duration_s}")
        if duration_s < t_min:
            raise CommandError(
                f"a {duration_s:.3g} s move would exceed the actuator limits "
                f"(velocity {velocity_max_m_s:g} m/s, acceleration {acceleration_max_m_s2:g} "
                f"m/s^2); it needs at least {t_min:.3g} s"
            )
        duration = duration_s
    return Trajectory(model, a, b, duration)


def _check_window(q: Array, s: Array, limits: Any, q_offset: Array | None) -> None:
    """CommandError if the sampled actuator path (with the fading offset) leaves a window."""
    path = q if q_offset is None else q + (1.0 - quintic(s)[0])[:, None] * q_offset
    lo = np.asarray(limits.position_min_m)
    hi = np.asarray(limits.position_max_m)
    bad = (path < lo) | (path > hi)
    if np.any(bad):
        k = int(np.argwhere(bad)[0][1])
        reach = float(path[:, k].min() if np.any(path[:, k] < lo[k]) else path[:, k].max())
        raise CommandError(
            f"the move would take actuator {k} to {reach:.6g} m, outside its position window "
            f"[{lo[k]:.6g}, {hi[k]:.6g}] m"
        )
