"""Structure-of-arrays assembly of eq. (17) and its solvers: the estimator's hot path.

The per-segment math is the kernel's (:mod:`continuum_wrench.estimation.segment_kernel`),
run either on Python floats (one configuration: ``math``, then one LAPACK call) or on (N,)
numpy arrays (a batch: every operation is a whole-column numpy call, no tiny trailing
axes). Agreement with the model's matrix assembly (``RobotModel.estimation_system``, the
gravity path) is a test.

The assembled system is A^T, rhs = grad E - J_nq^T tau and -J_nq^T (2n rows), where
A^T = [J_nv^T / l, J_nw^T] is J_nx^T with its force columns scaled by the robot's length l.

The forward statics of one configuration on floats (:func:`forward_one`,
:func:`forces_one`: a simulated plant's re-solve) and the configuration of one set of
actuator positions (:func:`configuration_one`: the live estimator at each new set) run the
same kernel.

Condition number: kappa_1(A^T) = ||A^T||_1 ||(A^T)^+||_1, exact, from the inverse (n = 3)
or the pseudo-inverse (n != 3); the same definition on both paths.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from itertools import chain
from operator import itemgetter
from typing import Any, NamedTuple, Protocol

import numpy as np
from scipy.linalg import lapack

from continuum_wrench.errors import ConvergenceError, NonFiniteError
from continuum_wrench.estimation import segment_kernel as _k
from continuum_wrench.estimation.kinematics import Array, Params
from continuum_wrench.estimation.segment_kernel import THETA_0

_dgesv = lapack.dgesv
_dgetri = lapack.dgetri
_dlange = lapack.dlange
_dgelsd = lapack.dgelsd
_dgelsd_lwork = lapack.dgelsd_lwork
_pack42 = struct.Struct("42d").pack  # A^T (6, 6) row-major, then rhs (6)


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
    unit_lengths: tuple[float, ...]  # L_t / l: the chain on these gives A^T directly
    eis: tuple[float, ...]
    kappas: tuple[float, ...]
    tcs: tuple[float, ...]
    radius: float
    inv_l: float
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    max_condition: float
    gravity_off: bool  # gravity off and the dead-band correction: what this module handles
    single_ok: bool  # ... and n == 3: what solve_one handles
    scale6: Array  # D = diag(1/l, 1/l, 1/l, 1, 1, 1): W = D y
    nq_pick: Callable[[list[Any]], tuple[Any, ...]]  # J_nq^T entries from their sources
    smooth: bool  # the smooth correction shape (simulated truth robots)
    weights: tuple[tuple[float, float, float], ...]  # gamma_t L_t g per segment
    has_mass: bool


def consts(model: _Model) -> Consts:
    """Constants of ``model`` for the assembly below."""
    p = model.params
    lim = [s.bend_limit_rad for s in model.segments]
    return Consts(
        model.n_segments,
        tuple(p.length.tolist()),
        tuple((p.length / model.length_scale_m).tolist()),
        tuple(p.ei.tolist()),
        tuple(p.kappa.tolist()),
        tuple(p.theta_c.tolist()),
        float(p.radius),
        1.0 / model.length_scale_m,
        tuple(THETA_0 - x - 1e-12 for x in lim),
        tuple(THETA_0 + x + 1e-12 for x in lim),
        float(model.max_condition),
        not p.mass.any() and not p.smooth,
        model.n_segments == 3 and not p.mass.any() and not p.smooth,
        np.array([1.0 / model.length_scale_m] * 3 + [1.0] * 3),
        itemgetter(*_nq_pattern(model.n_segments)),
        bool(p.smooth),
        tuple(
            (float(m * p.gravity[0]), float(m * p.gravity[1]), float(m * p.gravity[2]))
            for m in (p.mass * p.length).tolist()
        ),
        bool(p.mass.any()),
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
    # a non-finite value makes the sum non-finite; an overflowing sum of finite values only
    # costs the search below, which then finds nothing
    if not math.isfinite(sum(ps) + sum(ts)):
        for name, seq in (("psi", ps), ("tau", ts)):
            for i, x in enumerate(seq):
                if not math.isfinite(x):
                    raise NonFiniteError(f"{name} contains a non-finite value at index ({i},)")
    lower, upper = k.lower, k.upper
    for t in range(k.n):
        th = ps[2 * t]
        if th < lower[t] or th > upper[t]:
            model.check_psi(ps)  # raises OutOfRangeError with the full message


def assemble(
    k: Consts, ps: list[Any], ts: list[Any], vec: bool
) -> tuple[list[tuple[Any, ...]], list[Any], list[Any]]:
    """The rows of A^T (2n 6-tuples), rhs = grad E - J_nq^T tau (2n), eqs. (6)-(17), and the
    sources of J_nq^T (``k.nq_pick(src)`` gives its column-major entries; :func:`nq_matrix`
    negates).

    ``ps`` holds the 2n configuration values and ``ts`` the 3n backbone forces, each a float
    (``vec`` False) or an (N,) array (``vec`` True); the per-segment math is the kernel's
    (:mod:`continuum_wrench.estimation.segment_kernel`).
    """
    zero = np.zeros_like(ps[0]) if vec else 0.0
    n = k.n
    # with every length divided by l the chain's columns are those of A^T: J_nv / l, J_nw
    ch = _k.chain(ps, k.unit_lengths, tip_rot=False, frames=False)
    # tip to base, so that the sums of tau per backbone index over segments t..n-1 (the
    # eq. 10 coupling: segment t's bend moves the actuators of t and of every distal segment)
    # accumulate as we go
    rhs: list[Any] = [zero] * (2 * n)  # grad E - J_q^T tau, eqs. (13), (14)
    src: list[Any] = [zero] * (6 * n + 1)  # 0, then per segment dq/dtheta, dq/ddelta (J_tq)
    r, eis, lengths, kappas, tcs = k.radius, k.eis, k.lengths, k.kappas, k.tcs
    segments = ch.segments
    effective_bend, joint_terms, elastic_gradient = (
        _k.effective_bend,
        _k.joint_terms,
        _k.elastic_gradient,
    )
    s0 = s1 = s2 = zero
    for t in range(n - 1, -1, -1):
        e, cd, sd = segments[t]
        s0, s1, s2 = s0 + ts[3 * t], s1 + ts[3 * t + 1], s2 + ts[3 * t + 2]
        f, df = effective_bend(e, kappas[t], tcs[t])
        q, dth, dde = joint_terms(r, f, df, cd, sd)
        g_th, g_de = elastic_gradient(e, eis[t], lengths[t], q, dth, dde)
        a0, a1, a2 = dth
        b0, b1, b2 = dde
        rhs[2 * t] = g_th - (a0 * s0 + a1 * s1 + a2 * s2)
        rhs[2 * t + 1] = g_de - (b0 * s0 + b1 * s1 + b2 * s2)
        src[1 + 6 * t : 7 + 6 * t] = dth + dde
    return ch.columns, rhs, src


def solve_one(k: Consts, ps: list[float], ts: list[float]) -> tuple[Array, float, Array] | None:
    """Eq. (17) for one configuration of a 3-segment robot.

    A^T y = rhs by LU with partial pivoting (dgesv), X = (A^T)^-1 from the same LU (dgetri),
    so W = D y with D = diag(1/l, 1/l, 1/l, 1, 1, 1) and the condition kappa_1(A^T) =
    ||A^T||_1 ||X||_1. Returns (wrench (6,), condition, X, the J_nq^T sources), or None when
    the pose is too ill-conditioned for eq. (17) (the caller's general path then applies
    eq. 16). The sensitivity is :func:`sensitivity_one`.
    """
    rows, rhs, src = assemble(k, ps, ts, False)
    r0, r1, r2, r3, r4, r5 = rows
    # one conversion for A^T (row-major, 36) and rhs (6): packing the floats and viewing the
    # bytes is the cheapest way from Python floats to an array (read-only: LAPACK copies)
    buf = np.frombuffer(_pack42(*r0, *r1, *r2, *r3, *r4, *r5, *rhs))
    at = buf[:36].reshape(6, 6)
    lu, piv, y, info = _dgesv(at, buf[36:])
    if info:
        return None
    inv, info = _dgetri(lu, piv)
    # ||A^T||_1 as the inf-norm of its transpose, a Fortran-ordered view (no copy); dlange
    # adds each column's magnitudes in the same order either way
    cond = _dlange("I", at.T) * _dlange("1", inv)
    if info or not cond <= k.max_condition:
        return None
    return y * k.scale6, cond, inv, src  # type: ignore[return-value]


def sensitivity_one(k: Consts, inv: Array, src: list[float]) -> Array:
    """dW/dtau = -D (A^T)^-1 J_nq^T (6, 3n) from :func:`solve_one`'s inverse and sources."""
    return k.scale6[:, None] * (inv @ nq_matrix(k, src))


def assemble_single(k: Consts, psi: Array, tau: Array) -> tuple[Array, Array, list[float]]:
    """A (1, 6, 2n), rhs (1, 2n) and the -J_nq^T sources for one configuration, with the
    scalar assembly (cheaper than the array path for a batch of one)."""
    rows, rhs, src = assemble(k, psi.tolist(), tau.tolist(), False)
    return np.array(rows).T[None].copy(), np.array(rhs)[None], src


def nq_single(k: Consts, src: list[float]) -> Array:
    """-J_nq^T (1, 2n, 3n) from the sources of :func:`assemble_single`."""
    return nq_matrix(k, src)[None]


def nq_matrix(k: Consts, src: list[float]) -> Array:
    """-J_nq^T (2n, 3n) from the sources of :func:`assemble`."""
    return np.negative(np.array(k.nq_pick(src))).reshape((2 * k.n, 3 * k.n), order="F")


def assemble_batch(k: Consts, psi: Array, tau: Array) -> tuple[Array, Array, list[Array]]:
    """A (N, 6, 2n) = [J_nv / l; J_nw], rhs (N, 2n) and the -J_nq^T sources for a batch."""
    n = k.n
    rows, rhs_, src = assemble(k, list(psi.T), list(tau.T), True)
    flat = list(chain.from_iterable(zip(*rows, strict=True)))  # column-major A^T
    flat += rhs_
    soa = np.array(flat)  # (6 * 2n + 2n, N): column-major A^T == row-major A
    a = np.ascontiguousarray(soa[: 12 * n].T).reshape(psi.shape[0], 6, 2 * n)
    rhs = np.ascontiguousarray(soa[12 * n :].T)
    return a, rhs, src


def nq_batch(k: Consts, src: list[Array]) -> Array:
    """-J_nq^T (N, 2n, 3n) from the batch sources of :func:`assemble`."""
    n = k.n
    cols = np.negative(np.array(k.nq_pick(src)))  # (2n * 3n, N) column-major
    return np.ascontiguousarray(cols.T).reshape(-1, 3 * n, 2 * n).swapaxes(-1, -2)


# ---------------------------------------------------------------------- forward statics


class Forward(NamedTuple):
    """Eq. (13)'s terms at one set of actuator positions, as Python floats
    (:func:`forward_one`)."""

    psi: list[float]  # [theta_1L, delta_1, ...] from q
    residual: list[float]  # q - joint_values(psi): each segment's common mode (3n)
    tip_rot: tuple[float, ...]  # R_n as 9 column entries
    tip_pos: tuple[float, float, float]  # P_n
    columns: list[tuple[float, ...]]  # J_nx column j as (vx, vy, vz, wx, wy, wz)
    grad: list[float]  # dE/dpsi (2n): elastic, eq. (14), plus gravity
    jq: list[tuple[tuple[float, ...], tuple[float, ...]]]  # per segment (dq/dtheta, dq/ddelta)


def configuration_one(model: _Model, k: Consts, q: list[float]) -> list[float]:
    """psi (2n floats) from the actuator positions q (3n floats): the inverse of eq. (10)
    per segment (:func:`continuum_wrench.estimation.segment_kernel.local_bend`, then the
    inverse of the correction), the kernel ``RobotModel.configuration`` runs on arrays
    (equal within rounding: math.atan2 and numpy's arctan2 can differ in the last bit; a
    test). Non-finite q raises NonFiniteError; psi outside the bend limits raises
    OutOfRangeError (through ``model.check_psi``)."""
    if not math.isfinite(sum(q)):
        i = next(i for i, x in enumerate(q) if not math.isfinite(x))
        raise NonFiniteError(f"q contains a non-finite value at index ({i},)")
    n, r = k.n, k.radius
    ps: list[float] = []
    p0 = p1 = p2 = 0.0
    for t in range(n):
        c0, c1, c2 = q[3 * t], q[3 * t + 1], q[3 * t + 2]
        # the local q_t = q_t - q_{t-1}
        phi_eff, delta = _k.local_bend(c0 - p0, c1 - p1, c2 - p2, r)
        p0, p1, p2 = c0, c1, c2
        phi = -_k.inverse_effective_bend(-phi_eff, k.kappas[t], k.tcs[t], k.smooth)
        th = THETA_0 - phi
        if th < k.lower[t] or th > k.upper[t]:
            model.check_psi([*ps, th, delta, *([THETA_0, 0.0] * (n - t - 1))])  # raises
        ps += [th, delta]
    return ps


def forward_one(model: _Model, k: Consts, q: list[float]) -> Forward:
    """psi from the actuator positions q (3n floats) and the statics terms there: the
    kernel's math on floats, the same as ``RobotModel.configuration``, ``joint_values`` and
    ``statics_terms`` on arrays (equal within rounding: a test), without numpy's cost per
    call on 3-element arrays. q must be finite; psi outside the bend limits raises
    :class:`~continuum_wrench.errors.OutOfRangeError` (through ``model.check_psi``)."""
    ps = configuration_one(model, k, q)
    n, r = k.n, k.radius
    ch = _k.chain(ps, k.lengths, tip_rot=True, jacobian=True, frames=k.has_mass)
    grad: list[float] = []
    jq = []
    residual: list[float] = []
    a0 = a1 = a2 = 0.0  # the coupled joint values of the segments so far, eq. (10)
    for t in range(n):
        e, cd, sd = ch.segments[t]
        f, df = _k.effective_bend(e, k.kappas[t], k.tcs[t], k.smooth)
        ql, dth, dde = _k.joint_terms(r, f, df, cd, sd)
        a0, a1, a2 = a0 + ql[0], a1 + ql[1], a2 + ql[2]
        residual += [q[3 * t] - a0, q[3 * t + 1] - a1, q[3 * t + 2] - a2]
        grad += _k.elastic_gradient(e, k.eis[t], k.lengths[t], ql, dth, dde)
        jq.append((dth, dde))
    if k.has_mass:
        gg = _k.gravity_gradient(
            ch.segments, ch.base_rot, ch.end_pos, ch.local, k.lengths, list(k.weights)
        )
        grad = [grad[2 * t + c] + gg[t][c] for t in range(n) for c in (0, 1)]
    assert ch.tip_rot is not None
    return Forward(ps, residual, ch.tip_rot, ch.tip_pos, ch.columns, grad, jq)


_GELSD: dict[int, tuple[int, int]] = {}


def forces_one(k: Consts, fw: Forward, wrench: list[float]) -> list[float]:
    """Eq. (13) solved for tau (3n): the minimum-norm solution of J_nq^T tau = grad E -
    J_nx^T W, by LAPACK's SVD least squares (dgelsd) with the cut-off of ``numpy.linalg.pinv``
    (singular values at or below 1e-15 of the largest count as zero), as
    ``RobotModel.forces_from_terms`` on the same terms."""
    n = k.n
    w0, w1, w2, w3, w4, w5 = wrench
    rhs = [
        g - (c0 * w0 + c1 * w1 + c2 * w2 + c3 * w3 + c4 * w4 + c5 * w5)
        for g, (c0, c1, c2, c3, c4, c5) in zip(fw.grad, fw.columns, strict=True)
    ]
    b = np.array([*rhs, *([0.0] * n)]).reshape(3 * n, 1)  # dgelsd's b holds max(m, n) rows
    # J_nq^T (2n, 3n): row (segment kk, theta | delta) holds the local partials of kk in
    # every channel block t >= kk (eq. 10)
    rows = []
    for kk, (dth, dde) in enumerate(fw.jq):
        lead = (0.0,) * (3 * kk)
        rows += [lead + dth * (n - kk), lead + dde * (n - kk)]
    a = np.array(rows)
    if n not in _GELSD:
        work, iwork, info = _dgelsd_lwork(2 * n, 3 * n, 1, 1e-15)
        _GELSD[n] = (int(work), int(iwork))
    lwork, liwork = _GELSD[n]
    x, _, _, info = _dgelsd(a, b, lwork, liwork, 1e-15)
    if info:
        raise ConvergenceError(f"eq. (13): the SVD of J_nq^T did not converge (dgelsd info {info})")
    return x[:, 0].tolist()
