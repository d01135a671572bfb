"""Structure-of-arrays assembly of eq. (17) and its solvers: the estimator's hot path.

The same equations as the matrix-form reference in kinematics.py / energy.py, written one
scalar at a time so that they run either on Python floats (one configuration: ``math`` for
the 2x2/3x3 blocks, then one LAPACK LU factorisation) or on (N,) numpy arrays (a batch:
every operation is a whole-column numpy call, no tiny trailing axes). Agreement with the
matrix-form reference is a test.

The assembled block is [A^T | grad E - J_nq^T tau | -J_nq^T] (2n rows), where
A^T = [J_nv^T / l, J_nw^T] is J_nx^T with its force columns scaled by the robot's length l.

Condition number: kappa_1(A^T) = ||A^T||_1 ||(A^T)^+||_1, exact, from the inverse (n = 3)
or the pseudo-inverse (n != 3); the same definition on both paths.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from itertools import chain
from operator import itemgetter
from typing import Any, NamedTuple, Protocol

import numpy as np
from scipy.linalg import lapack

from continuum_wrench.errors import NonFiniteError
from continuum_wrench.estimation.kinematics import SERIES_EPS, THETA_0, Array, Params

_C1, _S1 = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
_C2, _S2 = math.cos(4 * math.pi / 3), math.sin(4 * math.pi / 3)
_dgetrf = lapack.dgetrf
_dgetri = lapack.dgetri
_dlange = lapack.dlange


class _Model(Protocol):
    """What this module reads of a :class:`continuum_wrench.estimation.model.RobotModel`.

    Typed by shape: the model imports this module, so this module does not import it.
    """

    max_condition: float

    @property
    def segments(self) -> tuple[Any, ...]: ...

    @property
    def n_segments(self) -> int: ...

    @property
    def length_scale_m(self) -> float: ...

    @property
    def params(self) -> Params: ...

    def check_psi(self, psi: Any) -> Array: ...


class Consts(NamedTuple):
    """Per-model constants as Python floats (built once per model)."""

    n: int
    lengths: tuple[float, ...]
    eis: tuple[float, ...]
    kappas: tuple[float, ...]
    tcs: tuple[float, ...]
    radius: float
    inv_l: float
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_condition: float
    gravity_off: bool  # gravity off and the dead-band correction: what this module handles
    nq_pick: Callable[[list[Any]], tuple[Any, ...]]  # -J_nq^T entries from their sources


def consts(model: _Model) -> Consts:
    """Constants of ``model`` for the assembly below."""
    p = model.params
    lim = [s.bend_limit_rad for s in model.segments]
    return Consts(
        model.n_segments,
        tuple(p.length.tolist()),
        tuple(p.ei.tolist()),
        tuple(p.kappa.tolist()),
        tuple(p.theta_c.tolist()),
        float(p.radius),
        1.0 / model.length_scale_m,
        tuple(THETA_0 - x - 1e-12 for x in lim),
        tuple(THETA_0 + x + 1e-12 for x in lim),
        float(model.max_condition),
        not p.mass.any() and not p.smooth,
        itemgetter(*_nq_pattern(model.n_segments)),
    )


def _nq_pattern(n: int) -> tuple[int, ...]:
    """Column-major source indices of -J_nq^T (eq. 10): the column of channel (t, i) holds
    segment kk's (theta, delta) partials of backbone i for kk <= t and zeros below."""
    out = []
    for t in range(n):
        for i in range(3):
            for kk in range(n):
                out += [1 + 6 * kk + i, 4 + 6 * kk + i] if kk <= t else [0, 0]
    return tuple(out)


def check_one(model: _Model, k: Consts, ps: list[float], ts: list[float]) -> None:
    """Finite and within the bend limits, in plain Python (raises the typed errors)."""
    try:
        total = math.fsum(ps) + math.fsum(ts)
    except (ValueError, OverflowError):  # inf - inf, or an overflowing partial sum
        total = math.nan
    if not math.isfinite(total):
        for name, seq in (("psi", ps), ("tau", ts)):
            for i, x in enumerate(seq):
                if not math.isfinite(x):
                    raise NonFiniteError(f"{name} contains a non-finite value at index ({i},)")
    for t in range(k.n):
        th = ps[2 * t]
        if th < k.lower[t] or th > k.upper[t]:
            model.check_psi(ps)  # raises OutOfRangeError with the full message


def assemble(k: Consts, ps: list[Any], ts: list[Any], vec: bool) -> tuple[list[Any], list[Any]]:
    """Column-major entries of [A^T | rhs] (2n x 7), eqs. (6)-(17), and the sources of
    -J_nq^T (``k.nq_pick(src)`` gives its column-major entries).

    ``ps`` holds the 2n configuration values and ``ts`` the 3n backbone forces, each a float
    (``vec`` False) or an (N,) array (``vec`` True).
    """
    if vec:
        cos, sin, fabs = np.cos, np.sin, np.abs
        zero = np.zeros_like(ps[0])
    else:
        cos, sin, fabs = math.cos, math.sin, abs
        zero = 0.0
    n = k.n
    r = k.radius
    # Q = R_{t-1} Rz(-delta_t) by columns (q0, q1, q2); in that frame segment t bends in
    # its x-z plane, so (eq. 6) v0 = L a q0 + L c q2, v1 = -L b q1, w0 = -q1,
    # w1 = cos(theta) q0 + (sin(theta) - 1) q2, p_t = L b q0 + L s0 q2 (MODEL.md forms)
    x0, y0, z0, x1, y1, z1, x2, y2, z2 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    cols = []  # per joint column (vx, vy, vz, wx, wy, wz) in {b1}
    rhs = []  # grad E - J_q^T tau
    nq = []  # per segment: (-dq/dtheta, -dq/ddelta) for its 3 backbones
    # suffix sums of tau per backbone index over segments t..n-1 (eq. 10 coupling)
    suffix: list[tuple[Any, Any, Any]] = [(zero, zero, zero)] * n
    acc0 = acc1 = acc2 = zero
    for t in range(n - 1, -1, -1):
        acc0, acc1, acc2 = acc0 + ts[3 * t], acc1 + ts[3 * t + 1], acc2 + ts[3 * t + 2]
        suffix[t] = (acc0, acc1, acc2)
    for t in range(n):
        th = ps[2 * t]
        de = ps[2 * t + 1]
        L = k.lengths[t]
        e = th - THETA_0
        if vec:
            small = fabs(e) < SERIES_EPS
            es = np.where(small, 1.0, e)
            ce, se = cos(es), sin(es)
            ie = 1.0 / es
            e2 = e * e
            a = np.where(
                small,
                -0.5 + e2 * (0.125 - e2 * (1.0 / 144.0 - e2 * (7.0 / 40320.0))),
                (1.0 - ce - es * se) * ie * ie,
            )
            b = np.where(small, e * (-0.5 + e2 * (1.0 / 24.0 - e2 / 720.0)), (ce - 1.0) * ie)
            c = np.where(
                small, e * (-1.0 / 3.0 + e2 * (1.0 / 30.0 - e2 / 840.0)), (es * ce - se) * ie * ie
            )
            s0 = np.where(small, 1.0 - e2 * (1.0 / 6.0 - e2 * (1.0 / 120.0 - e2 / 5040.0)), se * ie)
            ct, st = cos(th), sin(th)
        elif -SERIES_EPS < e < SERIES_EPS:
            e2 = e * e
            a = -0.5 + e2 * (0.125 - e2 * (1.0 / 144.0 - e2 * (7.0 / 40320.0)))
            b = e * (-0.5 + e2 * (1.0 / 24.0 - e2 / 720.0))
            c = e * (-1.0 / 3.0 + e2 * (1.0 / 30.0 - e2 / 840.0))
            s0 = 1.0 - e2 * (1.0 / 6.0 - e2 * (1.0 / 120.0 - e2 / 5040.0))
            ct, st = cos(th), sin(th)
        else:
            ce, se = cos(e), sin(e)
            ie = 1.0 / e
            a = (1.0 - ce - e * se) * ie * ie
            b = (ce - 1.0) * ie
            c = (e * ce - se) * ie * ie
            s0 = se * ie
            ct, st = -se, ce  # theta = pi/2 + eps
        cd, sd = cos(de), sin(de)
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
        sm1 = st - 1.0
        px = px + Lb * x0 + Ls * x2
        py = py + Lb * y0 + Ls * y2
        pz = pz + Lb * z0 + Ls * z2
        # columns with the -w x P_t part of the arm term of eq. (8) folded in now; the
        # +w x P_n part is added once P_n is known
        wx, wy, wz = ct * x0 + sm1 * x2, ct * y0 + sm1 * y2, ct * z0 + sm1 * z2
        cols.append(
            (
                La * x0 + Lc * x2 + y1 * pz - z1 * py,
                La * y0 + Lc * y2 + z1 * px - x1 * pz,
                La * z0 + Lc * z2 + x1 * py - y1 * px,
                -x1,
                -y1,
                -z1,
            )
        )
        cols.append(
            (
                -Lb * x1 - wy * pz + wz * py,
                -Lb * y1 - wz * px + wx * pz,
                -Lb * z1 - wx * py + wy * px,
                wx,
                wy,
                wz,
            )
        )
        if t < n - 1:
            # R_t = Q Ry(phi) Rz(d), eq. (4); cos phi = sin theta, sin phi = cos theta
            u0, v0_, w0_ = st * x0 - ct * x2, st * y0 - ct * y2, st * z0 - ct * z2
            x2, y2, z2 = ct * x0 + st * x2, ct * y0 + st * y2, ct * z0 + st * z2
            x0, y0, z0, x1, y1, z1 = (
                cd * u0 + sd * x1,
                cd * v0_ + sd * y1,
                cd * w0_ + sd * z1,
                cd * x1 - sd * u0,
                cd * y1 - sd * v0_,
                cd * z1 - sd * w0_,
            )
        # joint values within the segment (eq. 2 / eq. 25 as read in MODEL.md: f(eps) =
        # sign(eps) max(kappa |eps| - theta_c, 0)) and the gradient of eq. (14)
        kap = k.kappas[t]
        mag = kap * fabs(e) - k.tcs[t]
        if vec:
            live = mag >= 0.0
            f = np.where(live, np.sign(e) * mag, 0.0)
            rdf = np.where(live, r * kap, 0.0)
        elif mag >= 0.0:
            f = -mag if e < 0.0 else (mag if e > 0.0 else 0.0)
            rdf = r * kap
        else:
            f = rdf = 0.0
        rf = r * f
        c1, s1 = cd * _C1 - sd * _S1, sd * _C1 + cd * _S1
        c2, s2 = cd * _C2 - sd * _S2, sd * _C2 + cd * _S2
        i0 = 1.0 / (L + rf * cd)
        i1 = 1.0 / (L + rf * c1)
        i2 = 1.0 / (L + rf * c2)
        ei = k.eis[t]
        half = 0.5 * e * e * ei
        nth = (-rdf * cd, -rdf * c1, -rdf * c2)
        nde = (rf * sd, rf * s1, rf * s2)
        s_0, s_1, s_2 = suffix[t]
        rhs.append(
            e * ei * (1.0 / L + i0 + i1 + i2)
            - half * rdf * (cd * i0 * i0 + c1 * i1 * i1 + c2 * i2 * i2)
            + nth[0] * s_0
            + nth[1] * s_1
            + nth[2] * s_2
        )
        rhs.append(
            half * rf * (sd * i0 * i0 + s1 * i1 * i1 + s2 * i2 * i2)
            + nde[0] * s_0
            + nde[1] * s_1
            + nde[2] * s_2
        )
        nq.append((nth, nde))
    inv_l = k.inv_l
    rows = [  # row j of A^T: [(v + w x P_n) / l, w] with v already holding -w x P_t
        (
            (u + b_ * pz - c_ * py) * inv_l,
            (v + c_ * px - a_ * pz) * inv_l,
            (w + a_ * py - b_ * px) * inv_l,
            a_,
            b_,
            c_,
        )
        for u, v, w, a_, b_, c_ in cols
    ]
    src = [zero]
    for nth, nde in nq:
        src.extend(nth)
        src.extend(nde)
    flat = list(chain.from_iterable(zip(*rows, strict=True)))  # column-major A^T
    flat.extend(rhs)
    return flat, src


def solve_one(
    k: Consts, ps: list[float], ts: list[float]
) -> tuple[Array, float, Array, list[float]] | tuple[None, Array, list[float]]:
    """Eq. (17) for one configuration of a 3-segment robot.

    Returns (wrench (6,), condition, scaled inverse of A^T, -J_nq^T sources), or, when the
    pose is too ill-conditioned for eq. (17), (None, block [A^T | rhs], sources) for the
    caller's eq. (16). The sensitivity is ``inverse @ nq_matrix(k, sources)``.
    """
    flat, src = assemble(k, ps, ts, False)
    block = np.array(flat).reshape((6, 7), order="F")
    at = block[:, :6]
    lu, piv, info = _dgetrf(at)
    if info:
        return None, block, src
    inv, info = _dgetri(lu, piv)
    cond = _dlange("1", at) * _dlange("1", inv)
    if info or not cond <= k.max_condition:
        return None, block, src
    inv[:3] *= k.inv_l
    return inv.dot(block[:, 6]), cond, inv, src


def assemble_single(k: Consts, psi: Array, tau: Array) -> tuple[Array, Array, list[float]]:
    """A (1, 6, 2n), rhs (1, 2n) and the -J_nq^T sources for one configuration, with the
    scalar assembly (cheaper than the array path for a batch of one)."""
    flat, src = assemble(k, psi.tolist(), tau.tolist(), False)
    m = 2 * k.n
    arr = np.array(flat)
    return arr[: 6 * m].reshape(1, 6, m), arr[6 * m :].reshape(1, m), src


def nq_single(k: Consts, src: list[float]) -> Array:
    """-J_nq^T (1, 2n, 3n) from the sources of :func:`assemble_single`."""
    return nq_matrix(k, src)[None]


def nq_matrix(k: Consts, src: list[float]) -> Array:
    """-J_nq^T (2n, 3n) from the sources of :func:`assemble`."""
    return np.array(k.nq_pick(src)).reshape((2 * k.n, 3 * k.n), order="F")


def assemble_batch(k: Consts, psi: Array, tau: Array) -> tuple[Array, Array, list[Array]]:
    """A (N, 6, 2n) = [J_nv / l; J_nw], rhs (N, 2n) and the -J_nq^T sources for a batch."""
    n = k.n
    flat, src = assemble(k, list(psi.T), list(tau.T), True)
    soa = np.array(flat)  # (6 * 2n + 2n, N): column-major A^T == row-major A
    a = np.ascontiguousarray(soa[: 12 * n].T).reshape(psi.shape[0], 6, 2 * n)
    rhs = np.ascontiguousarray(soa[12 * n :].T)
    return a, rhs, src


def nq_batch(k: Consts, src: list[Array]) -> Array:
    """-J_nq^T (N, 2n, 3n) from the batch sources of :func:`assemble`."""
    n = k.n
    cols = np.array(k.nq_pick(src))  # (2n * 3n, N) column-major
    return np.ascontiguousarray(cols.T).reshape(-1, 3 * n, 2 * n).swapaxes(-1, -2)
