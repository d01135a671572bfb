"""Vectorised kinematics of a multi-segment continuum robot (MODEL.md; paper eqs. 2-10).

Conventions (MODEL.md, from [12] and eq. 4 of the paper): psi_t = [theta_tL, delta_t],
theta_0 = pi/2 is straight, eps_t = theta_tL - theta_0 (<= 0 when bent), the bend angle is
phi_t = -eps_t. Segment t's end disk in its base frame: R_t = Rz(-delta) Ry(phi) Rz(delta),
p_t = (L/phi) [cos d (1 - cos phi), -sin d (1 - cos phi), sin phi].

Every function takes arrays with arbitrary leading (batch) dimensions and a trailing segment
axis of length n. Near straight (|eps| < 1e-2) the quotients are replaced by their series,
never evaluated as 0/0.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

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
    "jacobian_x",
    "joint_values",
    "local_joint_values",
    "segment_kinematics",
    "split",
    "stack_frames",
]

THETA_0 = np.pi / 2.0
BETA = 2.0 * np.pi / 3.0
SERIES_EPS = 1e-2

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


def _series_or_exact(eps: Array, series, exact) -> Array:
    small = np.abs(eps) < SERIES_EPS
    safe = np.where(small, 1.0, eps)
    return np.where(small, series(eps), exact(safe))


def coeff_abc(eps: Array) -> tuple[Array, Array, Array, Array]:
    """a, b, c of J_v (MODEL.md) and s0 = sin(eps)/eps of the position, series near 0.

    b = (cos eps - 1)/eps and s0 are the position factors; a = db/deps, c = ds0/deps.
    """
    a = _series_or_exact(
        eps,
        lambda e: -0.5 + e**2 / 8.0 - e**4 / 144.0 + 7.0 * e**6 / 40320.0,
        lambda e: (1.0 - np.cos(e) - e * np.sin(e)) / e**2,
    )
    b = _series_or_exact(
        eps,
        lambda e: -e / 2.0 + e**3 / 24.0 - e**5 / 720.0,
        lambda e: (np.cos(e) - 1.0) / e,
    )
    c = _series_or_exact(
        eps,
        lambda e: -e / 3.0 + e**3 / 30.0 - e**5 / 840.0,
        lambda e: (e * np.cos(e) - np.sin(e)) / e**2,
    )
    s0 = _series_or_exact(
        eps,
        lambda e: 1.0 - e**2 / 6.0 + e**4 / 120.0 - e**6 / 5040.0,
        lambda e: np.sin(e) / e,
    )
    return a, b, c, s0


def coeff_centroid(eps: Array) -> tuple[Array, Array, Array, Array]:
    """Arc-centroid factors g1, g2 (MODEL.md) and their derivatives d/deps."""
    g1 = _series_or_exact(
        eps,
        lambda e: -e / 6.0 + e**3 / 120.0 - e**5 / 5040.0,
        lambda e: (np.sin(e) - e) / e**2,
    )
    g2 = _series_or_exact(
        eps,
        lambda e: 0.5 - e**2 / 24.0 + e**4 / 720.0,
        lambda e: (1.0 - np.cos(e)) / e**2,
    )
    dg1 = _series_or_exact(
        eps,
        lambda e: -1.0 / 6.0 + e**2 / 40.0 - e**4 / 1008.0,
        lambda e: ((np.cos(e) - 1.0) * e - 2.0 * (np.sin(e) - e)) / e**3,
    )
    dg2 = _series_or_exact(
        eps,
        lambda e: -e / 12.0 + e**3 / 180.0,
        lambda e: (e * np.sin(e) - 2.0 * (1.0 - np.cos(e))) / e**3,
    )
    return g1, g2, dg1, dg2


class SegmentKinematics(NamedTuple):
    """Local kinematics of every segment, each with shape (..., n, ...)."""

    rot: Array  # (..., n, 3, 3) R_t in the segment's base frame
    pos: Array  # (..., n, 3)    p_t in the segment's base frame
    jv: Array  # (..., n, 3, 2) J_tv, columns theta_tL, delta_t
    jw: Array  # (..., n, 3, 2) J_tw


def segment_kinematics(theta: Array, delta: Array, length: Array) -> SegmentKinematics:
    """Eqs. (4)-(6) of the paper for every segment at once."""
    eps = theta - THETA_0
    a, b, c, s0 = coeff_abc(eps)
    cd, sd = np.cos(delta), np.sin(delta)
    ct, st = np.cos(theta), np.sin(theta)
    cphi, sphi = st, ct  # phi = pi/2 - theta
    v = 1.0 - cphi
    rot = np.empty((*theta.shape, 3, 3))
    rot[..., 0, 0] = 1.0 - v * cd * cd
    rot[..., 0, 1] = v * cd * sd
    rot[..., 0, 2] = cd * sphi
    rot[..., 1, 0] = v * cd * sd
    rot[..., 1, 1] = 1.0 - v * sd * sd
    rot[..., 1, 2] = -sd * sphi
    rot[..., 2, 0] = -sphi * cd
    rot[..., 2, 1] = sphi * sd
    rot[..., 2, 2] = cphi
    pos = np.stack([length * cd * b, -length * sd * b, length * s0], axis=-1)
    jv = np.empty((*theta.shape, 3, 2))
    jv[..., 0, 0] = length * cd * a
    jv[..., 0, 1] = -length * sd * b
    jv[..., 1, 0] = -length * sd * a
    jv[..., 1, 1] = -length * cd * b
    jv[..., 2, 0] = length * c
    jv[..., 2, 1] = 0.0
    jw = np.empty((*theta.shape, 3, 2))
    jw[..., 0, 0] = -sd
    jw[..., 0, 1] = cd * ct
    jw[..., 1, 0] = -cd
    jw[..., 1, 1] = -sd * ct
    jw[..., 2, 0] = 0.0
    jw[..., 2, 1] = st - 1.0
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
    """Frames of a stacked robot in {b1}."""

    base_rot: Array  # (..., n, 3, 3) R_{t-1}: rotation of segment t's base
    base_pos: Array  # (..., n, 3)    P_{t-1}: position of segment t's base
    end_pos: Array  # (..., n, 3)    P_t: end-disk position of segment t
    tip_rot: Array  # (..., 3, 3)    R_n
    tip_pos: Array  # (..., 3)       P_n


def stack_frames(seg: SegmentKinematics) -> Stack:
    """Compose the segment transforms base to tip (eq. 4 stacked).

    R_t = R_{t-1} R_t^loc and P_t = P_{t-1} + R_{t-1} p_t.
    """
    lead = seg.pos.shape[:-2]
    n = seg.pos.shape[-2]
    base_rot = np.empty((*lead, n, 3, 3))
    base_pos = np.empty((*lead, n, 3))
    end_pos = np.empty((*lead, n, 3))
    rot = np.broadcast_to(np.eye(3), (*lead, 3, 3)).copy()
    pos = np.zeros((*lead, 3))
    for t in range(n):
        base_rot[..., t, :, :] = rot
        base_pos[..., t, :] = pos
        pos = pos + np.einsum("...ij,...j->...i", rot, seg.pos[..., t, :])
        rot = rot @ seg.rot[..., t, :, :]
        end_pos[..., t, :] = pos
    return Stack(base_rot, base_pos, end_pos, rot, pos)


def jacobian_x(seg: SegmentKinematics, frames: Stack) -> Array:
    """J_nx (..., 6, 2n), eqs. (6)/(8) generalised: block column k is
    [R_{k-1} J_kv - (P_n - P_k)^ R_{k-1} J_kw ; R_{k-1} J_kw]."""
    jv = frames.base_rot @ seg.jv  # (..., n, 3, 2)
    jw = frames.base_rot @ seg.jw
    arm = frames.tip_pos[..., None, :] - frames.end_pos  # (..., n, 3)
    # -(arm)^ w = w x arm, column by column
    lin = jv + np.swapaxes(cross(np.swapaxes(jw, -1, -2), arm[..., None, :]), -1, -2)
    lead = seg.pos.shape[:-2]
    n = seg.pos.shape[-2]
    out = np.empty((*lead, 6, 2 * n))
    out[..., :3, :] = np.swapaxes(lin, -2, -3).reshape(*lead, 3, 2 * n)
    out[..., 3:, :] = np.swapaxes(jw, -2, -3).reshape(*lead, 3, 2 * n)
    return out


def effective_bend(
    eps: Array, kappa: Array, theta_c: Array, smooth: bool = False
) -> tuple[Array, Array]:
    """Corrected joint-space bend f(eps) and its slope df/deps (eq. 25, MODEL.md reading).

    Dead band (default, the MODEL.md reading): f(eps) = sign(eps) max(kappa |eps| -
    theta_c, 0), equal to kappa eps + theta_c for a bent segment (eps < 0), zero in the dead
    band |eps| < theta_c/kappa, and exactly eps when uncorrected (kappa = 1, theta_c = 0).

    Smooth (``smooth=True``, for simulated truth robots): f(eps) = kappa eps - theta_c
    tanh(eps / w), w = 2 |theta_c| / kappa. It tends to the same kappa eps + theta_c for a
    bent segment (within 0.5 % of theta_c beyond a bend of 3 w), passes through 0 at straight
    with slope kappa (1 - sign(theta_c) / 2), between kappa / 2 and 3 kappa / 2, and is
    strictly increasing, so J_nq never vanishes and the statics stay regular near straight.
    """
    if smooth:
        w = np.where(theta_c != 0.0, 2.0 * np.abs(theta_c) / kappa, 1.0)
        th = np.tanh(eps / w)
        f = kappa * eps - theta_c * th
        df = kappa - (theta_c / w) * (1.0 - th * th)
        return f, df
    mag = kappa * np.abs(eps) - theta_c
    live = mag >= 0.0
    f = np.where(live, np.sign(eps) * mag, 0.0)
    df = np.where(live, kappa, 0.0) * np.ones_like(eps)
    return f, df


def inverse_effective_bend(f: Array, kappa: Array, theta_c: Array, smooth: bool = False) -> Array:
    """eps <= 0 from a joint-space bend f <= 0 (the inverse of :func:`effective_bend` on the
    bent side); 0 for f == 0 (straight, or inside the dead band)."""
    if not smooth:
        return np.where(f < 0.0, (f - theta_c) / kappa, 0.0)
    eps = np.where(f < 0.0, (f - theta_c) / kappa, 0.0)
    for _ in range(50):  # Newton on a strictly increasing function with slope >= kappa / 2
        g, dg = effective_bend(eps, kappa, theta_c, True)
        step = (g - f) / dg
        eps = eps - step
        if np.all(np.abs(step) < 1e-15):
            break
    return eps


def local_joint_values(theta: Array, delta: Array, p: Params) -> tuple[Array, Array, Array]:
    """Local joint values q_ti (eq. 2 / eq. 25) and their partials, each (..., n, 3).

    Returns q, dq/dtheta_L, dq/ddelta for backbone i of each segment within that segment.
    """
    eps = theta - THETA_0
    f, df = effective_bend(eps, p.kappa, p.theta_c, p.smooth)
    di = delta[..., None] + BETA * np.arange(3)
    cdi, sdi = np.cos(di), np.sin(di)
    q = p.radius * cdi * f[..., None]
    dq_dtheta = p.radius * cdi * df[..., None]
    dq_ddelta = -p.radius * sdi * f[..., None]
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
