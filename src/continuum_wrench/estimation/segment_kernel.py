"""The per-segment math, written once (MODEL.md; paper eqs. 2, 4-10, 14, 25).

Every function here takes Python floats (one configuration, the estimator's single-sample
path and teleop's 1 kHz loop: ``math`` on scalars, no numpy overhead) or numpy arrays of any
one shape (a batch, or the (..., n) arrays of :mod:`continuum_wrench.estimation.kinematics`),
and returns the same kind. The only place the two differ is the choice between the series
and the exact quotients near straight: an ``if`` on a float, ``np.where`` on an array.

Conventions (MODEL.md, from [12] and eq. 4 of the paper): theta_0 = pi/2 is straight,
eps = theta_L - theta_0 (<= 0 when bent), phi = -eps is the bend angle, delta is the angle of
the bending plane, backbone i sits at delta + (i - 1) beta, beta = 2 pi / 3.

Frames are 9-tuples of columns (c0x, c0y, c0z, c1x, c1y, c1z, c2x, c2y, c2z). In the plane
frame Q = R_{t-1} Rz(-delta_t) segment t bends in Q's x-z plane, so (eqs. 4-6)

    p_t = L b q0 + L s0 q2                                    (end-disk position)
    J_tv = [L a q0 + L c q2,  -L b q1]                        (columns theta_tL, delta_t)
    J_tw = [-q1,  cos(theta) q0 + (sin(theta) - 1) q2]
    R_t = Q Ry(phi) Rz(delta)

with a, b, c, s0 of :func:`bend`; stacked base to tip, block column k of J_nx is
[R_{k-1} J_kv - (P_n - P_k)^ R_{k-1} J_kw ; R_{k-1} J_kw] (eq. 8).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "BETA",
    "SERIES_EPS",
    "THETA_0",
    "Chain",
    "bend",
    "centroid",
    "chain",
    "coefficients",
    "effective_bend",
    "elastic_gradient",
    "gravity_gradient",
    "inverse_effective_bend",
    "joint_terms",
    "local_bend",
]

THETA_0 = math.pi / 2.0
BETA = 2.0 * math.pi / 3.0
#: below this |eps| the quotients are replaced by their series, never evaluated as 0/0
SERIES_EPS = 1e-2

_C1, _S1 = math.cos(BETA), math.sin(BETA)
_C2, _S2 = math.cos(2.0 * BETA), math.sin(2.0 * BETA)

#: a float or a numpy array (of one shape throughout a call)
Num = Any


def _abc_series(e: Num) -> tuple[Num, Num, Num, Num]:
    e2 = e * e
    return (
        -0.5 + e2 * (0.125 - e2 * (1.0 / 144.0 - e2 * (7.0 / 40320.0))),
        e * (-0.5 + e2 * (1.0 / 24.0 - e2 / 720.0)),
        e * (-1.0 / 3.0 + e2 * (1.0 / 30.0 - e2 / 840.0)),
        1.0 - e2 * (1.0 / 6.0 - e2 * (1.0 / 120.0 - e2 / 5040.0)),
    )


def _abc_exact(e: Num, ce: Num, se: Num) -> tuple[Num, Num, Num, Num]:
    ie = 1.0 / e
    return (1.0 - ce - e * se) * ie * ie, (ce - 1.0) * ie, (e * ce - se) * ie * ie, se * ie


def bend(theta: Num) -> tuple[Num, Num, Num, Num, Num, Num, Num]:
    """(eps, a, b, c, s0, cos theta, sin theta) of one segment angle theta_L (MODEL.md).

    a = (1 - cos eps - eps sin eps)/eps^2, b = (cos eps - 1)/eps, c = (eps cos eps -
    sin eps)/eps^2 (J_x) and s0 = sin(eps)/eps (the position); b and s0 are the position
    factors, a = db/deps and c = ds0/deps. Series for |eps| < SERIES_EPS.
    """
    if isinstance(theta, float):
        e = theta - THETA_0
        if -SERIES_EPS < e < SERIES_EPS:
            a, b, c, s0 = _abc_series(e)
            return e, a, b, c, s0, math.cos(theta), math.sin(theta)
        ce, se = math.cos(e), math.sin(e)
        a, b, c, s0 = _abc_exact(e, ce, se)
        return e, a, b, c, s0, -se, ce  # theta = pi/2 + eps
    th = np.asarray(theta, dtype=np.float64)
    e = th - THETA_0
    if not np.any(np.abs(e) < SERIES_EPS):  # a batch of bent segments: as on floats
        ce, se = np.cos(e), np.sin(e)
        a, b, c, s0 = _abc_exact(e, ce, se)
        return e, a, b, c, s0, -se, ce
    a, b, c, s0 = coefficients(e)
    return e, a, b, c, s0, np.cos(th), np.sin(th)


def _series_or_exact(
    eps: Num,
    series: Callable[[Num], tuple[Num, ...]],
    exact: Callable[[Num, Num, Num], tuple[Num, ...]],
) -> tuple[Num, ...]:
    """``series(eps)`` for |eps| < SERIES_EPS, else ``exact(eps, cos eps, sin eps)``: an
    ``if`` on a float, ``np.where`` on an array (the quotients never see 0/0)."""
    if isinstance(eps, float):
        if -SERIES_EPS < eps < SERIES_EPS:
            return series(eps)
        return exact(eps, math.cos(eps), math.sin(eps))
    e = np.asarray(eps, dtype=np.float64)
    small = np.abs(e) < SERIES_EPS
    if not small.any():
        return exact(e, np.cos(e), np.sin(e))
    es = np.where(small, 1.0, e)
    quotients = exact(es, np.cos(es), np.sin(es))
    return tuple(np.where(small, s, x) for s, x in zip(series(e), quotients, strict=True))


def coefficients(eps: Num) -> tuple[Num, Num, Num, Num]:
    """(a, b, c, s0) of :func:`bend` from eps itself (a float or an array)."""
    return _series_or_exact(eps, _abc_series, _abc_exact)  # type: ignore[return-value]


def _centroid_series(e: Num) -> tuple[Num, Num, Num, Num]:
    e2 = e * e
    return (
        e * (-1.0 / 6.0 + e2 * (1.0 / 120.0 - e2 / 5040.0)),
        0.5 - e2 * (1.0 / 24.0 - e2 / 720.0),
        -1.0 / 6.0 + e2 * (1.0 / 40.0 - e2 / 1008.0),
        e * (-1.0 / 12.0 + e2 / 180.0),
    )


def _centroid_exact(e: Num, ce: Num, se: Num) -> tuple[Num, Num, Num, Num]:
    ie = 1.0 / e
    return (
        (se - e) * ie * ie,
        (1.0 - ce) * ie * ie,
        ((ce - 1.0) * e - 2.0 * (se - e)) * ie * ie * ie,
        (e * se - 2.0 * (1.0 - ce)) * ie * ie * ie,
    )


def centroid(eps: Num) -> tuple[Num, Num, Num, Num]:
    """Arc-centroid factors g1 = (sin eps - eps)/eps^2, g2 = (1 - cos eps)/eps^2 (MODEL.md)
    and their derivatives d/deps; series for |eps| < SERIES_EPS."""
    return _series_or_exact(eps, _centroid_series, _centroid_exact)  # type: ignore[return-value]


class Chain(NamedTuple):
    """A stacked robot in {b1} from :func:`chain` (columns of frames as 9-tuples)."""

    tip_rot: tuple[Num, ...] | None  # R_n (None unless asked for)
    tip_pos: tuple[Num, Num, Num]  # P_n
    columns: list[tuple[Num, ...]]  # J_nx column j as (vx, vy, vz, wx, wy, wz), eq. (8)
    segments: list[tuple[Num, Num, Num]]  # per segment (eps, cos delta, sin delta)
    base_rot: list[tuple[Num, ...]]  # R_{t-1} per segment
    end_pos: list[tuple[Num, Num, Num]]  # P_t per segment
    local: list[tuple[Num, ...]]  # R_{t-1}-frame columns: J_tv, J_tw of segment t in {b1}


def chain(
    ps: list[Num],
    lengths: tuple[float, ...],
    tip_rot: bool = True,
    jacobian: bool = True,
    frames: bool = True,
) -> Chain:
    """Eqs. (4)-(8) base to tip for ``ps`` = [theta_1L, delta_1, ..., theta_nL, delta_n].

    Returns the tip frame, the columns of J_nx in {b1} (moment about P_n), and per segment
    eps, cos/sin delta (for the joint-space terms), R_{t-1}, P_t and R_{t-1} [J_tv, J_tw].
    ``tip_rot`` False skips the last segment's rotation (the estimator does not need it),
    ``jacobian`` False the Jacobian columns (``columns`` and ``local`` are then empty),
    ``frames`` False the record of R_{t-1} (``base_rot`` is then empty).
    """
    scalar = isinstance(ps[0], float)
    cos, sin = (math.cos, math.sin) if scalar else (np.cos, np.sin)
    zero = 0.0 if scalar else np.zeros(np.shape(ps[0]))
    n = len(lengths)
    x0, y0, z0, x1, y1, z1, x2, y2, z2 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    segs = []
    base_rot = []
    end_pos = []
    local = []
    rot: tuple[Num, ...] | None = None
    for t in range(n):
        th = ps[2 * t]
        de = ps[2 * t + 1]
        L = lengths[t]
        e, a, b, c, s0, ct, st = bend(th)
        cd, sd = cos(de), sin(de)
        segs.append((e, cd, sd))
        if frames:
            base_rot.append((x0, y0, z0, x1, y1, z1, x2, y2, z2))
        # Q = R_{t-1} Rz(-d): col0 = cd r0 - sd r1, col1 = sd r0 + cd r1, col2 = r2
        if t == 0:
            x0, y0, z0, x1, y1, z1 = cd, -sd, zero, sd, cd, zero
        else:
            x0, y0, z0, x1, y1, z1 = (
                cd * x0 - sd * x1,
                cd * y0 - sd * y1,
                cd * z0 - sd * z1,
                sd * x0 + cd * x1,
                sd * y0 + cd * y1,
                sd * z0 + cd * z1,
            )
        La, Lb, Lc, Ls = L * a, L * b, L * c, L * s0
        nLb = -Lb  # (-Lb) * x, negated once
        sm1 = st - 1.0
        px = px + Lb * x0 + Ls * x2
        py = py + Lb * y0 + Ls * y2
        pz = pz + Lb * z0 + Ls * z2
        end_pos.append((px, py, pz))
        if jacobian:
            local.append(
                (
                    La * x0 + Lc * x2,
                    La * y0 + Lc * y2,
                    La * z0 + Lc * z2,
                    -x1,
                    -y1,
                    -z1,
                    nLb * x1,
                    nLb * y1,
                    nLb * z1,
                    ct * x0 + sm1 * x2,
                    ct * y0 + sm1 * y2,
                    ct * z0 + sm1 * z2,
                )
            )
        if t < n - 1 or tip_rot:
            # R_t = Q Ry(phi) Rz(d), eq. (4); cos phi = sin theta, sin phi = cos theta
            u0, v0, w0 = st * x0 - ct * x2, st * y0 - ct * y2, st * z0 - ct * z2
            x2, y2, z2 = ct * x0 + st * x2, ct * y0 + st * y2, ct * z0 + st * z2
            x0, y0, z0, x1, y1, z1 = (
                cd * u0 + sd * x1,
                cd * v0 + sd * y1,
                cd * w0 + sd * z1,
                cd * x1 - sd * u0,
                cd * y1 - sd * v0,
                cd * z1 - sd * w0,
            )
    if tip_rot:
        rot = (x0, y0, z0, x1, y1, z1, x2, y2, z2)
    cols = []
    for (qx, qy, qz), (vx, vy, vz, wx, wy, wz, ux, uy, uz, ox, oy, oz) in zip(
        end_pos[:-1] if jacobian else (), local[:-1], strict=True
    ):
        # R J_v - (P_n - P_t)^ R J_w = R J_v + w x (P_n - P_t), eq. (8)
        ax, ay, az = px - qx, py - qy, pz - qz
        cols.append(
            (vx + wy * az - wz * ay, vy + wz * ax - wx * az, vz + wx * ay - wy * ax, wx, wy, wz)
        )
        cols.append(
            (ux + oy * az - oz * ay, uy + oz * ax - ox * az, uz + ox * ay - oy * ax, ox, oy, oz)
        )
    if jacobian:  # the last segment's arm P_n - P_n is zero
        cols += (local[-1][0:6], local[-1][6:12])
    return Chain(rot, (px, py, pz), cols, segs, base_rot, end_pos, local)


def effective_bend(eps: Num, kappa: Num, theta_c: Num, smooth: bool = False) -> tuple[Num, Num]:
    """Corrected joint-space bend f(eps) and its slope df/deps (eq. 25, MODEL.md reading).

    Dead band (default, the MODEL.md reading): f(eps) = sign(eps) max(kappa |eps| -
    theta_c, 0), equal to kappa eps + theta_c for a bent segment (eps < 0), zero in the dead
    band |eps| < theta_c/kappa, and exactly eps when uncorrected (kappa = 1, theta_c = 0).

    Smooth (``smooth=True``, for simulated truth robots): f(eps) = kappa eps - theta_c
    tanh(eps / w), w = 2 |theta_c| / kappa. It tends to the same kappa eps + theta_c for a
    bent segment (within 0.5 % of theta_c beyond a bend of 3 w), passes through 0 at straight
    with slope kappa (1 - sign(theta_c) / 2), between kappa / 2 and 3 kappa / 2, and is
    strictly increasing, so J_nq never vanishes and the statics stay regular near straight.
    A float ``eps`` takes float ``kappa`` and ``theta_c``.
    """
    scalar = isinstance(eps, float)  # then kappa and theta_c are floats too
    if smooth:
        if scalar:
            w = 2.0 * abs(theta_c) / kappa if theta_c != 0.0 else 1.0
            th = math.tanh(eps / w)
        else:
            w = np.where(theta_c != 0.0, 2.0 * np.abs(theta_c) / kappa, 1.0)
            th = np.tanh(eps / w)
        return kappa * eps - theta_c * th, kappa - (theta_c / w) * (1.0 - th * th)
    if scalar:
        mag = kappa * abs(eps) - theta_c
        if mag >= 0.0:
            return (-mag if eps < 0.0 else (mag if eps > 0.0 else 0.0)), kappa
        return 0.0, 0.0
    mag = kappa * np.abs(eps) - theta_c
    live = mag >= 0.0
    f = np.where(live, np.sign(eps) * mag, 0.0)
    df = np.where(live, kappa, 0.0) * np.ones_like(eps)
    return f, df


def inverse_effective_bend(f: Num, kappa: Num, theta_c: Num, smooth: bool = False) -> Num:
    """eps <= 0 from a joint-space bend f <= 0: the inverse of :func:`effective_bend` on the
    bent side, 0 for f >= 0 (straight, or inside the dead band). The smooth shape is
    inverted by Newton's method (strictly increasing, slope >= kappa / 2). A float ``f``
    takes float ``kappa`` and ``theta_c``."""
    scalar = isinstance(f, float)
    if scalar:
        eps = (f - theta_c) / kappa if f < 0.0 else 0.0
    else:
        eps = np.where(f < 0.0, (f - theta_c) / kappa, 0.0)
    if smooth:
        for _ in range(50):
            g, dg = effective_bend(eps, kappa, theta_c, True)
            step = (g - f) / dg
            eps = eps - step
            if (abs(step) < 1e-15) if scalar else np.all(np.abs(step) < 1e-15):
                break
    return eps


def local_bend(l0: Num, l1: Num, l2: Num, radius: float) -> tuple[Num, Num]:
    """(phi_eff, delta) of one segment from its local joint values q_t0, q_t1, q_t2: the
    least-squares inverse of eq. (2) over the common mode (sum_i q_ti carries no
    configuration). phi_eff = |(x, y)| with x = -(2 / 3r) sum_i q_i cos((i - 1) beta),
    y = (2 / 3r) sum_i q_i sin((i - 1) beta) is the corrected (joint-space) bend, delta =
    atan2(y, x) its plane, 0 for a straight segment."""
    scale = 2.0 / (3.0 * radius)
    x = -scale * (l0 + l1 * _C1 + l2 * _C2)
    y = scale * (l1 * _S1 + l2 * _S2)
    if isinstance(x, float):
        phi = math.sqrt(x * x + y * y)
        return phi, (math.atan2(y, x) if phi > 0.0 else 0.0)
    phi = np.sqrt(x * x + y * y)
    return phi, np.where(phi > 0.0, np.arctan2(y, x), 0.0)


def joint_terms(
    radius: float, f: Num, df: Num, cd: Num, sd: Num
) -> tuple[tuple[Num, Num, Num], tuple[Num, Num, Num], tuple[Num, Num, Num]]:
    """Local joint values of one segment (eq. 2 / eq. 25 as read in MODEL.md) and their
    partials, from the corrected bend f, its slope df and cos/sin delta: q_i = r cos(delta_i)
    f, dq_i/dtheta_L = r cos(delta_i) df, dq_i/ddelta = -r sin(delta_i) f with delta_i =
    delta + (i - 1) beta, each a 3-tuple over the backbones; J_tq row i is (dq_i/dtheta_L,
    dq_i/ddelta)."""
    c1, s1 = cd * _C1 - sd * _S1, sd * _C1 + cd * _S1
    c2, s2 = cd * _C2 - sd * _S2, sd * _C2 + cd * _S2
    rf, rdf = radius * f, radius * df
    nrf = -rf  # (-rf) * s, negated once: the same bits as before
    return (
        (rf * cd, rf * c1, rf * c2),
        (rdf * cd, rdf * c1, rdf * c2),
        (nrf * sd, nrf * s1, nrf * s2),
    )


def elastic_gradient(
    eps: Num, ei: Num, length: Num, q: tuple[Num, ...], dth: tuple[Num, ...], dde: tuple[Num, ...]
) -> tuple[Num, Num]:
    """dE_t/dtheta_L and dE_t/ddelta of eq. (14) for one segment, with L_i = L + q_i:
    E_t = (eps^2 / 2) [E I / L + sum_i E I / L_i]; ``q`` are the local joint values and
    ``dth``, ``dde`` their partials, as from :func:`joint_terms`."""
    i0 = 1.0 / (length + q[0])
    i1 = 1.0 / (length + q[1])
    i2 = 1.0 / (length + q[2])
    half = 0.5 * eps * eps * ei
    j0, j1, j2 = i0 * i0, i1 * i1, i2 * i2
    d_theta = eps * ei * (1.0 / length + i0 + i1 + i2) - half * (
        dth[0] * j0 + dth[1] * j1 + dth[2] * j2
    )
    d_delta = -half * (dde[0] * j0 + dde[1] * j1 + dde[2] * j2)
    return d_theta, d_delta


def gravity_gradient(
    segments: list[tuple[Num, Num, Num]],
    base_rot: list[tuple[Num, ...]],
    end_pos: list[tuple[Num, Num, Num]],
    local: list[tuple[Num, ...]],
    lengths: tuple[float, ...],
    weights: list[tuple[float, float, float]],
) -> list[tuple[Num, Num]]:
    """dE_g/dtheta_tL and dE_g/ddelta_t per segment, E_g = -sum_t (P_{t-1} + R_{t-1} c_t) . w_t
    (MODEL.md's gravity; the paper differentiated it numerically), w_t = gamma_t L_t g the
    weight of segment t and c_t its arc centroid in its base frame (:func:`centroid`).

    The inputs are a :func:`chain`'s ``segments``, ``base_rot``, ``end_pos`` and ``local``.
    Segment k's own centroid moves through c_k; every distal centroid x_t (t > k) moves
    rigidly with segment k's end disk: dx_t/dpsi_k = R_{k-1} J_kv + (R_{k-1} J_kw) x (x_t -
    P_k), so column k gathers the distal weight W_k = sum_{t>k} w_t and its moment about P_k,
    sum_{t>k} x_t x w_t - P_k x W_k (accumulated tip to base).
    """
    n = len(lengths)
    xs = []
    out: list[tuple[Num, Num]] = []
    px = py = pz = 0.0
    for t in range(n):
        e, cd, sd = segments[t]
        g1, g2, dg1, dg2 = centroid(e)
        L = lengths[t]
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = base_rot[t]
        wx, wy, wz = weights[t]
        lcg, lsg = L * cd * g1, L * sd * g1  # c_t = (L cd g1, -L sd g1, L g2)
        c2 = L * g2
        xs.append(
            (
                px + r0 * lcg - r3 * lsg + r6 * c2,
                py + r1 * lcg - r4 * lsg + r7 * c2,
                pz + r2 * lcg - r5 * lsg + r8 * c2,
            )
        )
        # dc/dtheta = (L cd dg1, -L sd dg1, L dg2), dc/ddelta = (-L sd g1, -L cd g1, 0)
        a0, a1, a2 = L * cd * dg1, -(L * sd * dg1), L * dg2
        own_th = (
            (r0 * a0 + r3 * a1 + r6 * a2) * wx
            + (r1 * a0 + r4 * a1 + r7 * a2) * wy
            + (r2 * a0 + r5 * a1 + r8 * a2) * wz
        )
        own_de = (
            (-r0 * lsg - r3 * lcg) * wx + (-r1 * lsg - r4 * lcg) * wy + (-r2 * lsg - r5 * lcg) * wz
        )
        out.append((-own_th, -own_de))
        px, py, pz = end_pos[t]
    # tip to base: the distal weight and its moment about the origin, then about P_k
    sx = sy = sz = 0.0  # sum of w_t, t > k
    mx = my = mz = 0.0  # sum of x_t x w_t, t > k
    for k in range(n - 2, -1, -1):
        wx, wy, wz = weights[k + 1]
        x0, x1, x2 = xs[k + 1]
        sx, sy, sz = sx + wx, sy + wy, sz + wz
        mx, my, mz = mx + (x1 * wz - x2 * wy), my + (x2 * wx - x0 * wz), mz + (x0 * wy - x1 * wx)
        qx, qy, qz = end_pos[k]
        ax = mx - (qy * sz - qz * sy)
        ay = my - (qz * sx - qx * sz)
        az = mz - (qx * sy - qy * sx)
        vx, vy, vz, ox, oy, oz, ux, uy, uz, hx, hy, hz = local[k]
        d_th, d_de = out[k]
        out[k] = (
            d_th - ((vx * sx + vy * sy + vz * sz) + (ox * ax + oy * ay + oz * az)),
            d_de - ((ux * sx + uy * sy + uz * sz) + (hx * ax + hy * ay + hz * az)),
        )
    return out
