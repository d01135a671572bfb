"""Vectorised kinematics of a multi-segment continuum robot (MODEL.md; paper eqs. 2-10).

Conventions (MODEL.md, from [12] and eq. 4 of the paper): psi_t = [theta_tL, delta_t],
theta_0 = pi/2 is straight, eps_t = theta_tL - theta_0 (<= 0 when bent), the bend angle is
phi_t = -eps_t. Segment t's end disk in its base frame: R_t = Rz(-delta) Ry(phi) Rz(delta),
p_t = (L/phi) [cos d (1 - cos phi), -sin d (1 - cos phi), sin phi].

Every function takes arrays with arbitrary leading (batch) dimensions and a trailing segment
axis of length n, and evaluates the per-segment kernel
(:mod:`continuum_wrench.estimation.segment_kernel`) on them: the same code the estimator's
single-sample path and teleop run on floats. Near straight (|eps| < 1e-2) the quotients are
replaced by their series, never evaluated as 0/0.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.estimation import segment_kernel as _k
from continuum_wrench.estimation.segment_kernel import BETA, SERIES_EPS, THETA_0

__all__ = [
    "BETA",
    "SERIES_EPS",
    "THETA_0",
    "Params",
    "SegmentKinematics",
    "Stack",
    "coeff_abc",
    "coeff_centroid",
    "cross",
    "effective_bend",
    "inverse_effective_bend",
    "jacobian_q",
    "joint_values",
    "local_joint_values",
    "segment_kinematics",
    "split",
    "stack",
]

Array = NDArray[np.float64]


class Params(NamedTuple):
    """Per-segment constants, arrays of shape (n,), plus the robot-wide pitch radius."""

    length: Array  # L_t [m]
    ei: Array  # E_t I_t [N m^2], primary and secondary backbones alike
    kappa: Array  # correction kappa_t (1 when uncorrected), eq. 25 as read in MODEL.md
    theta_c: Array  # correction theta_tc [rad] (0 when uncorrected)
    mass: Array  # gamma_t [kg/m] along the primary backbone
    radius: float  # r [m], pitch radius of the secondary backbones
    gravity: Array  # (3,) gravity vector in {b1} [m/s^2]
    smooth: bool = False  # smooth correction shape instead of the dead band (see below)


def split(psi: Array) -> tuple[Array, Array]:
    """Split psi (..., 2n) into theta_L (..., n) and delta (..., n)."""
    return psi[..., 0::2], psi[..., 1::2]


def coeff_abc(eps: Array) -> tuple[Array, Array, Array, Array]:
    """a, b, c of J_v (MODEL.md) and s0 = sin(eps)/eps of the position, series near 0
    (:func:`continuum_wrench.estimation.segment_kernel.coefficients`)."""
    return _k.coefficients(np.asarray(eps, dtype=np.float64))


def coeff_centroid(eps: Array) -> tuple[Array, Array, Array, Array]:
    """Arc-centroid factors g1, g2 (MODEL.md) and their derivatives d/deps
    (:func:`continuum_wrench.estimation.segment_kernel.centroid`)."""
    return _k.centroid(np.asarray(eps, dtype=np.float64))


class SegmentKinematics(NamedTuple):
    """Local kinematics of every segment, each with shape (..., n, ...)."""

    rot: Array  # (..., n, 3, 3) R_t in the segment's base frame
    pos: Array  # (..., n, 3)    p_t in the segment's base frame
    jv: Array  # (..., n, 3, 2) J_tv, columns theta_tL, delta_t
    jw: Array  # (..., n, 3, 2) J_tw


def segment_kinematics(theta: Array, delta: Array, length: Array) -> SegmentKinematics:
    """Eqs. (4)-(6) of the paper for every segment at once: the kernel's one-segment chain
    (:func:`continuum_wrench.estimation.segment_kernel.chain`) on the (..., n) arrays."""
    theta = np.asarray(theta, dtype=np.float64)
    delta = np.asarray(delta, dtype=np.float64)
    ch = _k.chain([theta, delta], (length,))
    shape = np.broadcast_shapes(theta.shape, delta.shape, np.shape(length))
    rot = np.empty((*shape, 3, 3))
    r = ch.tip_rot
    assert r is not None
    for j in range(3):
        for i in range(3):
            rot[..., i, j] = r[3 * j + i]
    pos = np.empty((*shape, 3))
    for i in range(3):
        pos[..., i] = ch.tip_pos[i]
    jv = np.empty((*shape, 3, 2))
    jw = np.empty((*shape, 3, 2))
    for j in range(2):
        col = ch.columns[j]
        for i in range(3):
            jv[..., i, j] = col[i]
            jw[..., i, j] = col[3 + i]
    return SegmentKinematics(rot, pos, jv, jw)


def cross(u: Array, v: Array) -> Array:
    """Cross product over the last axis (batch-friendly, no np.cross overhead)."""
    return np.stack(
        [
            u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
            u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
            u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0],
        ],
        axis=-1,
    )


class Stack(NamedTuple):
    """Frames and J_nx of a stacked robot in {b1}."""

    base_rot: Array  # (..., n, 3, 3) R_{t-1}: rotation of segment t's base
    base_pos: Array  # (..., n, 3)    P_{t-1}: position of segment t's base
    end_pos: Array  # (..., n, 3)    P_t: end-disk position of segment t
    tip_rot: Array  # (..., 3, 3)    R_n
    tip_pos: Array  # (..., 3)       P_n
    jv: Array  # (..., n, 3, 2) R_{t-1} J_tv: segment t's linear Jacobian in {b1}
    jw: Array  # (..., n, 3, 2) R_{t-1} J_tw
    jx: Array  # (..., 6, 2n)   J_nx, eq. (8)


def _entries(values: list[Any], lead: tuple[int, ...]) -> Array:
    """Stack a list of floats / arrays of shape ``lead`` along a new last axis."""
    if not lead:  # one configuration: the kernel ran on floats
        return np.array(values, dtype=np.float64)
    return np.stack([v if isinstance(v, np.ndarray) else np.full(lead, v) for v in values], axis=-1)


def stack(theta: Array, delta: Array, length: Array) -> Stack:
    """Eqs. (4)-(8) base to tip for every segment: the kernel's chain
    (:func:`continuum_wrench.estimation.segment_kernel.chain`) on (..., n) arrays.

    R_t = R_{t-1} R_t^loc, P_t = P_{t-1} + R_{t-1} p_t, and block column k of J_nx is
    [R_{k-1} J_kv - (P_n - P_k)^ R_{k-1} J_kw ; R_{k-1} J_kw].
    """
    theta = np.asarray(theta, dtype=np.float64)
    delta = np.asarray(delta, dtype=np.float64)
    lead = np.broadcast_shapes(theta.shape, delta.shape)[:-1]
    n = theta.shape[-1]
    ps: list[Any] = []
    for t in range(n):
        ps += [theta[..., t], delta[..., t]]
    ch = _k.chain(ps, tuple(float(x) for x in np.reshape(length, -1)))
    assert ch.tip_rot is not None
    # frames as columns: (..., 3 columns, 3 entries) -> swap to (..., row, column)
    base_rot = np.swapaxes(
        _entries([v for r in ch.base_rot for v in r], lead).reshape(*lead, n, 3, 3), -1, -2
    )
    end_pos = _entries([v for p in ch.end_pos for v in p], lead).reshape(*lead, n, 3)
    base_pos = np.concatenate([np.zeros((*lead, 1, 3)), end_pos[..., :-1, :]], axis=-2)
    tip_rot = np.swapaxes(_entries(list(ch.tip_rot), lead).reshape(*lead, 3, 3), -1, -2)
    tip_pos = _entries(list(ch.tip_pos), lead)
    # local: per segment (J_v col 0, J_w col 0, J_v col 1, J_w col 1), 3 entries each
    loc = _entries([v for j in ch.local for v in j], lead).reshape(*lead, n, 2, 2, 3)
    jv = np.swapaxes(loc[..., 0, :], -1, -2)
    jw = np.swapaxes(loc[..., 1, :], -1, -2)
    jx = np.swapaxes(
        _entries([v for c in ch.columns for v in c], lead).reshape(*lead, 2 * n, 6), -1, -2
    )
    return Stack(base_rot, base_pos, end_pos, tip_rot, tip_pos, jv, jw, jx)


def effective_bend(
    eps: Array, kappa: Array, theta_c: Array, smooth: bool = False
) -> tuple[Array, Array]:
    """Corrected joint-space bend f(eps) and its slope (eq. 25, MODEL.md reading), on arrays:
    :func:`continuum_wrench.estimation.segment_kernel.effective_bend`."""
    return _k.effective_bend(np.asarray(eps, dtype=np.float64), kappa, theta_c, smooth)


def inverse_effective_bend(f: Array, kappa: Array, theta_c: Array, smooth: bool = False) -> Array:
    """eps <= 0 from a joint-space bend f <= 0 (the inverse of :func:`effective_bend` on the
    bent side); 0 for f == 0 (straight, or inside the dead band): the kernel's
    (:func:`continuum_wrench.estimation.segment_kernel.inverse_effective_bend`) on arrays."""
    return _k.inverse_effective_bend(np.asarray(f, dtype=np.float64), kappa, theta_c, smooth)


def local_joint_values(theta: Array, delta: Array, p: Params) -> tuple[Array, Array, Array]:
    """Local joint values q_ti (eq. 2 / eq. 25) and their partials, each (..., n, 3).

    Returns q, dq/dtheta_L, dq/ddelta for backbone i of each segment within that segment
    (:func:`continuum_wrench.estimation.segment_kernel.joint_terms` on the arrays).
    """
    eps = np.asarray(theta, dtype=np.float64) - THETA_0
    f, df = _k.effective_bend(eps, p.kappa, p.theta_c, p.smooth)
    terms = _k.joint_terms(p.radius, f, df, np.cos(delta), np.sin(delta))
    q, dq_dtheta, dq_ddelta = (np.stack(np.broadcast_arrays(*x), axis=-1) for x in terms)
    return q, dq_dtheta, dq_ddelta


def jacobian_q(theta: Array, delta: Array, p: Params) -> Array:
    """J_nq (..., 3n, 2n), eq. (10): block (t, k) = J_kq for k <= t, zero otherwise."""
    _, dth, dde = local_joint_values(theta, delta, p)
    lead = theta.shape[:-1]
    n = theta.shape[-1]
    jq_loc = np.stack([dth, dde], axis=-1)  # (..., n, 3, 2)
    out = np.zeros((*lead, 3 * n, 2 * n))
    for t in range(n):
        for k in range(t + 1):
            out[..., 3 * t : 3 * t + 3, 2 * k : 2 * k + 2] = jq_loc[..., k, :, :]
    return out


def joint_values(theta: Array, delta: Array, p: Params) -> Array:
    """Coupled actuator displacements q (..., 3n), eq. (10): q_t = sum_{k<=t} q_k^local."""
    q, _, _ = local_joint_values(theta, delta, p)
    q = np.cumsum(q, axis=-2)
    return q.reshape(*theta.shape[:-1], 3 * theta.shape[-1])
