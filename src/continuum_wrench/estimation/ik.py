"""5-DOF inverse kinematics: probe tip position and probe axis (pure).

The task of palpation (the paper's Experiment II): put the tip of a straight probe of
length l, mounted along the end-disk axis z_n of segment n, at a point p* with the probe
axis along a unit direction a* (into the surface: minus its normal). Rotation about the
probe axis is free, so the task has 5 DOF and the 3-segment robot (2n = 6) one redundant
DOF, resolved by damped least squares (Wampler / Nakamura):

    p_tip = P_n + l R_n e_z,  v_tip = (J_nv - (l a)^ J_nw) psi_dot          (eqs. 6, 8)
    e = [p* - p_tip; s (B^T (a x a*))],   B = two unit vectors normal to a
    dpsi = J^T (J J^T + lambda^2 I)^-1 e,  J = [J_tip; s B^T J_nw]

lambda adapts (Levenberg-Marquardt): a step is taken only if it lowers the error.

with s a length that weights the axis error against the position error. The bend limits
of the model hold at every step (theta_tL clipped into them). A target is unreachable when
the iteration does not reach the tolerances: the result says so (``converged`` False and
the remaining errors), it does not raise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import InputError, UnreachableError
from continuum_wrench.estimation.kinematics import THETA_0

Array = NDArray[np.float64]

__all__ = ["IKResult", "probe_pose", "solve_probe_ik", "solve_probe_ik_from"]


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_probe_ik` (SI)."""

    psi: Array  # (2n,) the best configuration found
    converged: bool
    position_error_m: float
    axis_error_rad: float
    iterations: int
    reason: str  # "" when converged

    def require(self) -> Array:
        """psi, or UnreachableError naming the remaining errors."""
        if not self.converged:
            raise UnreachableError(self.reason)
        return self.psi


def probe_pose(model: Any, psi: Array, probe_length_m: float) -> tuple[Array, Array]:
    """Probe tip position (3,) and probe axis (3,) in {b1} at configuration psi."""
    rot, pos = model.tip_pose(psi)
    axis = rot[..., :, 2]
    return pos + probe_length_m * axis, axis


def _basis(a: Array) -> Array:
    """(3, 2): two unit vectors normal to the unit vector a."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = np.cross(a, helper)
    b1 /= np.linalg.norm(b1)
    return np.stack([b1, np.cross(a, b1)], axis=1)


def _skew(v: Array) -> Array:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def solve_probe_ik(
    model: Any,
    target_m: Any,
    axis: Any,
    probe_length_m: float,
    psi0: Any,
    *,
    restarts: int = 6,
    **options: Any,
) -> IKResult:
    """:func:`solve_probe_ik_from` ``psi0``, then (if that ends in a local minimum) from
    ``restarts`` deterministic seeds (bends of 30 deg, bending planes turned in steps of
    360 / restarts deg); the first converged result, else the one with the least error."""
    res = solve_probe_ik_from(model, target_m, axis, probe_length_m, psi0, **options)
    best = res
    n = model.n_segments
    for k in range(restarts):
        if best.converged:
            break
        seed = np.empty(2 * n)
        seed[0::2] = THETA_0 - math.radians(30.0)
        seed[1::2] = (2 * math.pi * k / restarts + np.arange(n) * math.pi / 3) % (2 * math.pi)
        seed[1::2] -= math.pi
        res = solve_probe_ik_from(model, target_m, axis, probe_length_m, seed, **options)
        if res.converged or (
            res.position_error_m + res.axis_error_rad * 0.05
            < best.position_error_m + best.axis_error_rad * 0.05
        ):
            best = res
    return best


def solve_probe_ik_from(
    model: Any,
    target_m: Any,
    axis: Any,
    probe_length_m: float,
    psi0: Any,
    *,
    position_tol_m: float = 1e-6,
    axis_tol_rad: float = 1e-5,
    damping: float = 1e-3,
    axis_weight_m: float = 0.05,
    max_iterations: int = 300,
    max_step_rad: float = 0.2,
) -> IKResult:
    """Damped-least-squares 5-DOF IK from ``psi0`` (see module doc).

    Args:
        model: an ``estimation.RobotModel`` (tip_pose, jacobian_x, bend limits).
        target_m: probe tip target (3,) in {b1}.
        axis: desired probe axis (3,), normalised here.
        probe_length_m: probe length along the end-disk axis.
        psi0: start configuration (2n,).
        damping: initial lambda, in the units of the weighted task (m); adapted
            (Levenberg-Marquardt) so that every accepted step lowers the error.
        axis_weight_m: s, the length that weighs 1 rad of axis error.
    """
    p_star = np.asarray(target_m, dtype=float).reshape(3)
    a_star = np.asarray(axis, dtype=float).reshape(3)
    if not (np.all(np.isfinite(p_star)) and np.all(np.isfinite(a_star))):
        raise InputError("IK target and axis must be finite")
    norm = float(np.linalg.norm(a_star))
    if norm == 0.0:
        raise InputError("IK probe axis must be a non-zero vector")
    a_star = a_star / norm
    if not (math.isfinite(probe_length_m) and probe_length_m >= 0.0):
        raise InputError(f"probe_length_m must be >= 0, got {probe_length_m!r}")
    psi = np.array(model.check_psi(psi0), dtype=float)
    lo = np.array([THETA_0 - s.bend_limit_rad for s in model.segments])
    hi = np.array([THETA_0 + s.bend_limit_rad for s in model.segments])
    lam = float(damping)

    def errors(q: Array) -> tuple[Array, Array, float, float, float]:
        rot, pos = model.tip_pose(q)
        a = rot[:, 2]
        e_p = p_star - (pos + probe_length_m * a)
        cross = np.cross(a, a_star)
        ang = math.atan2(float(np.linalg.norm(cross)), float(np.dot(a, a_star)))
        pe = float(np.linalg.norm(e_p))
        return a, e_p, pe, ang, pe + axis_weight_m * ang

    a, e_p, pos_err, ang, score = errors(psi)
    best = (score, psi.copy(), pos_err, ang)
    it = 0
    for it in range(1, max_iterations + 1):
        if pos_err <= position_tol_m and ang <= axis_tol_rad:
            return IKResult(psi, True, pos_err, ang, it, "")
        basis = _basis(a)
        cross = np.cross(a, a_star)
        sin_ang = float(np.linalg.norm(cross))
        e_o = cross * (ang / sin_ang) if sin_ang > 1e-12 else cross
        jx = model.jacobian_x(psi)
        j_tip = jx[:3] - _skew(probe_length_m * a) @ jx[3:]
        j = np.vstack([j_tip, axis_weight_m * (basis.T @ jx[3:])])
        e = np.concatenate([e_p, axis_weight_m * (basis.T @ e_o)])
        jjt = j @ j.T
        for _ in range(20):  # Levenberg-Marquardt: raise the damping until the error falls
            step = j.T @ np.linalg.solve(jjt + lam * lam * np.eye(5), e)
            biggest = float(np.max(np.abs(step)))
            if biggest > max_step_rad:
                step *= max_step_rad / biggest
            trial = psi + step
            trial[0::2] = np.clip(trial[0::2], lo, hi)
            trial[1::2] = (trial[1::2] + math.pi) % (2 * math.pi) - math.pi
            t_a, t_e, t_pe, t_ang, t_score = errors(trial)
            if t_score < score:
                psi, a, e_p, pos_err, ang, score = trial, t_a, t_e, t_pe, t_ang, t_score
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 4.0
        else:
            break  # no step lowers the error: a local minimum (or the bend limits)
        if score < best[0]:
            best = (score, psi.copy(), pos_err, ang)
    _, psi_b, pe, ae = best
    reason = (
        f"probe target {np.round(p_star * 1e3, 3).tolist()} mm with axis "
        f"{np.round(a_star, 4).tolist()} not reached in {it} iterations: remaining position "
        f"error {pe * 1e3:.3f} mm, axis error {math.degrees(ae):.3f} deg (outside the "
        "workspace or the bend limits)"
    )
    return IKResult(psi_b, False, pe, ae, it, reason)
