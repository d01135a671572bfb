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
from operator import itemgetter
from typing import Any, NamedTuple, Protocol

import numpy as np
from scipy.linalg import lapack

from continuum_wrench.errors import NonFiniteError
from continuum_wrench.estimation import segment_kernel as _k
from continuum_wrench.estimation.kinematics import Array, Params
from continuum_wrench.estimation.segment_kernel import THETA_0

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
    (``vec`` False) or an (N,) array (``vec`` True); the per-segment math is the kernel's
    (:mod:`continuum_wrench.estimation.segment_kernel`).
    """
    zero = np.zeros_like(ps[0]) if vec else 0.0
    n = k.n
    ch = _k.chain(ps, k.lengths, tip_rot=False)
    # suffix sums of tau per backbone index over segments t..n-1 (eq. 10 coupling)
    suffix: list[tuple[Any, Any, Any]] = [(zero, zero, zero)] * n
    acc0 = acc1 = acc2 = zero
    for t in range(n - 1, -1, -1):
        acc0, acc1, acc2 = acc0 + ts[3 * t], acc1 + ts[3 * t + 1], acc2 + ts[3 * t + 2]
        suffix[t] = (acc0, acc1, acc2)
    rhs = []  # grad E - J_q^T tau, eqs. (13), (14)
    src = [zero]  # per segment: -dq/dtheta, -dq/ddelta of its 3 backbones
    for t, (e, cd, sd) in enumerate(ch.segments):
        f, df = _k.effective_bend(e, k.kappas[t], k.tcs[t])
        q, dth, dde = _k.joint_terms(k.radius, f, df, _k.backbone_angles(cd, sd))
        g_th, g_de = _k.elastic_gradient(e, k.eis[t], k.lengths[t], q, dth + dde)
        s0, s1, s2 = suffix[t]
        rhs.append(g_th - (dth[0] * s0 + dth[1] * s1 + dth[2] * s2))
        rhs.append(g_de - (dde[0] * s0 + dde[1] * s1 + dde[2] * s2))
        src += (-dth[0], -dth[1], -dth[2], -dde[0], -dde[1], -dde[2])
    inv_l = k.inv_l
    # column-major A^T: row j of A^T is column j of J_nx with its force part divided by l
    cols = ch.columns
    flat = [c[0] * inv_l for c in cols]
    flat += [c[1] * inv_l for c in cols]
    flat += [c[2] * inv_l for c in cols]
    flat += [c[3] for c in cols]
    flat += [c[4] for c in cols]
    flat += [c[5] for c in cols]
    flat += rhs
    return flat, src


def solve_one(
    k: Consts, ps: list[float], ts: list[float]
) -> tuple[Array, float, Array, list[float]] | None:
    """Eq. (17) for one configuration of a 3-segment robot.

    Returns (wrench (6,), condition, scaled inverse of A^T, -J_nq^T sources), or None when
    the pose is too ill-conditioned for eq. (17) (the caller's general path then applies
    eq. 16). The sensitivity is ``inverse @ nq_matrix(k, sources)``.
    """
    flat, src = assemble(k, ps, ts, False)
    block = np.array(flat).reshape((6, 7), order="F")
    at = block[:, :6]
    lu, piv, info = _dgetrf(at)
    if info:
        return None
    inv, info = _dgetri(lu, piv)
    cond = _dlange("1", at) * _dlange("1", inv)
    if info or not cond <= k.max_condition:
        return None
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
