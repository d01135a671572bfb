"""Statics, the wrench estimate and the performance index (eqs. 13, 15-17, 22, 23).

    J_nq^T tau + J_nx^T W_e = grad E                                  (13)/(15)
    W_s = (J_nx^T)^+ (grad E - J_nq^T tau)                            (17)
    W_s = (J_nx^T)^+ (grad E - J_nq^T tau) + N eta                    (16)
    ||dW|| <= ||(J_nx^T)^+ J_nq^T||_F ||d tau||                       (22)
    chi = ||(J_nx^T)^+ J_nq^T||_F                                      (23)

Conditioning. J_nx^T mixes units (its force columns carry a length). The estimator works
with the dimensionless matrix A^T = [J_nv^T / l, J_nw^T], l = the robot's total length, and
reports ``condition`` = kappa_1(A^T) = ||A^T||_1 ||(A^T)^+||_1 (exact). When 2n == 6 and
the condition is at most ``max_condition`` eq. (17) is solved through the LU inverse;
otherwise (near-straight segments, n != 3 rank deficiency, or n > 3 redundancy) the
truncated SVD pseudo-inverse
(singular values below sigma_max / max_condition are dropped) gives eq. (16), with the prior
eta filling the null space. ``valid`` is True only when all six wrench components are
observable within ``max_condition``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from continuum_wrench.estimation.kinematics import Array

__all__ = [
    "CONDITION_CAP",
    "EstimateResult",
    "eq22_bounds",
    "kappa1",
    "matrix_system",
    "sensitivity_in_unit",
    "solve_system",
    "truncated_pinv",
]

#: Condition numbers are capped here so that an exactly singular case stays finite.
CONDITION_CAP = 1e16


class EstimateResult:
    """Result of :meth:`RobotModel.estimate_wrench` (eqs. 16/17, bound of eq. 22).

    Attributes:
        wrench: (..., 6) [fx fy fz mx my mz] in N and N m, in {b1}, moment about the end-disk
            centre of segment n; the wrench the environment applies on the robot.
        valid: (...) True when eq. (17) applies (all six components observable, condition
            at most the model's ``max_condition``); False when eq. (16) with the prior was used.
        condition: (...) kappa_1 of the scaled J_nx^T (finite, capped at 1e16).
        sensitivity: (..., 6, 3n) dW/dtau = -(J_nx^T)^+ J_nq^T in N/N and N m/N (computed
            on first access).
        tau_error_n: per-channel load-cell error (N) that ``force_bound_n`` and
            ``moment_bound_nm`` are computed for (the model's default unless given).
    """

    __slots__ = ("_lazy", "_sensitivity", "condition", "tau_error_n", "valid", "wrench")

    def __init__(
        self,
        wrench: Array,
        valid: Array,
        condition: Array,
        sensitivity: Array | None,
        tau_error_n: Array | float,
        lazy: Callable[[], Array] | None = None,
    ) -> None:
        self.wrench = wrench
        self.valid = valid
        self.condition = condition
        self.tau_error_n = tau_error_n
        self._sensitivity = sensitivity
        self._lazy = lazy

    @property
    def sensitivity(self) -> Array:
        """(..., 6, 3n) dW/dtau = -(J_nx^T)^+ J_nq^T."""
        if self._sensitivity is None:
            self._sensitivity = self._lazy()  # type: ignore[misc]
        return self._sensitivity

    def __repr__(self) -> str:
        return (
            f"EstimateResult(wrench={self.wrench!r}, valid={self.valid!r}, "
            f"condition={self.condition!r})"
        )

    @property
    def force(self) -> Array:
        """(..., 3) force part in N."""
        return self.wrench[..., :3]

    @property
    def moment(self) -> Array:
        """(..., 3) moment part in N m."""
        return self.wrench[..., 3:]

    @property
    def force_bound_n(self) -> Array:
        """Eq. (22) bound on ||df|| (N) for ``tau_error_n``."""
        return eq22_bounds(self.sensitivity, self.tau_error_n)[0]

    @property
    def moment_bound_nm(self) -> Array:
        """Eq. (22) bound on ||dm|| (N m) for ``tau_error_n``."""
        return eq22_bounds(self.sensitivity, self.tau_error_n)[1]

    def error_bound(self, tau_error_n: float | Array | None = None) -> tuple[Array, Array]:
        """Eq. (22): (bound on ||df|| in N, bound on ||dm|| in N m) for a per-channel error.

        ``tau_error_n`` is the largest error of each load cell (scalar or (..., 3n)); the
        bound uses ||dtau||_2 <= ||tau_error_n||_2 and the Frobenius norms of the force and
        moment rows of the sensitivity.
        """
        e = self.tau_error_n if tau_error_n is None else tau_error_n
        return eq22_bounds(self.sensitivity, e)

    def component_bound(self, tau_error_n: float | Array | None = None) -> Array:
        """Tight per-component bound (..., 6): |dW_j| <= sum_i |dW_j/dtau_i| e_i."""
        e = self.tau_error_n if tau_error_n is None else np.asarray(tau_error_n, float)
        e = np.broadcast_to(e, self.sensitivity.shape[:-2] + self.sensitivity.shape[-1:])
        return np.einsum("...ji,...i->...j", np.abs(self.sensitivity), np.abs(e))


def eq22_bounds(sensitivity: Array, tau_error_n: float | Array) -> tuple[Array, Array]:
    """Eq. (22): ||df|| <= ||S_f||_F ||e||, ||dm|| <= ||S_m||_F ||e||."""
    e = np.asarray(tau_error_n, dtype=np.float64)
    n_ch = sensitivity.shape[-1]
    e = np.broadcast_to(e, (*sensitivity.shape[:-2], n_ch)) if e.ndim else e
    e_norm = np.linalg.norm(e, axis=-1) if np.ndim(e) else float(e) * np.sqrt(n_ch)
    sf = np.sqrt(np.sum(sensitivity[..., :3, :] ** 2, axis=(-1, -2)))
    sm = np.sqrt(np.sum(sensitivity[..., 3:, :] ** 2, axis=(-1, -2)))
    return sf * e_norm, sm * e_norm


def kappa1(at: Array) -> Array:
    """kappa_1(A^T) = ||A^T||_1 ||(A^T)^+||_1 of (..., m, 6) matrices, capped and finite.

    A matrix without full rank min(m, 6) (numerically: a singular value at or below
    s_max max(m, 6) eps) gets CONDITION_CAP, not the condition of its pseudo-inverse.
    """
    u, s, vt = np.linalg.svd(at, full_matrices=False)
    tol = s[..., :1] * max(at.shape[-2:]) * np.finfo(float).eps
    live = s > tol
    with np.errstate(all="ignore"):
        inv_s = np.where(live, 1.0 / np.where(live, s, 1.0), 0.0)
        pinv = np.swapaxes(vt, -1, -2) @ (inv_s[..., :, None] * np.swapaxes(u, -1, -2))
        cond = np.abs(at).sum(axis=-2).max(axis=-1) * np.abs(pinv).sum(axis=-2).max(axis=-1)
    ok = np.all(live, axis=-1) & np.isfinite(cond)
    return np.where(ok, np.minimum(cond, CONDITION_CAP), CONDITION_CAP)


def truncated_pinv(a: Array, rel_tol: float) -> tuple[Array, Array]:
    """Pseudo-inverse of a (..., m, k) dropping singular values at or below rel_tol * s_max.

    Returns (pinv (..., k, m), singular values (..., min(m, k))).
    """
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    keep = s > (s[..., :1] * rel_tol)
    inv_s = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    pinv = np.swapaxes(vt, -1, -2) @ (inv_s[..., :, None] * np.swapaxes(u, -1, -2))
    return pinv, s


def matrix_system(
    jx: Array, jq: Array, grad: Array, tau: Array, length_scale: float
) -> tuple[Array, Array, Array]:
    """A (..., 6, 2n), rhs = grad E - J_nq^T tau (..., 2n) and -J_nq^T (..., 2n, 3n) from the
    matrix-form Jacobians, with A = [J_nv / l; J_nw] (so A^T is the scaled J_nx^T)."""
    a = jx.copy()
    a[..., :3, :] /= length_scale
    jqt = np.swapaxes(jq, -1, -2)
    rhs = grad - np.einsum("...ij,...j->...i", jqt, tau)
    return a, rhs, -jqt


def solve_system(
    a: Array, rhs: Array, prior: Array | None, length_scale: float, max_condition: float
) -> tuple[Array, Array, Array, Array]:
    """Batch eq. (16)/(17): solve A^T y = rhs for N systems, A (N, 6, 2n), rhs (N, 2n).

    Returns wrench (N, 6), valid (N,), condition (N,) and G (N, 6, 2n), the (pseudo-)inverse
    of J_nx^T actually applied (W = G rhs, plus the prior's null-space part for eq. 16), so
    that the sensitivity is G (-J_nq^T).
    """
    count, m = a.shape[0], a.shape[-1]
    g = np.empty((count, 6, m))
    direct = np.zeros(count, dtype=bool)
    with np.errstate(all="ignore"):
        if m == 6:
            try:
                inv_a = np.linalg.inv(a)  # inv(A)^T = inv(A^T)
                cond = np.abs(a).sum(axis=-1).max(axis=-1) * np.abs(inv_a).sum(axis=-1).max(axis=-1)
                cond = np.where(np.isfinite(cond), np.minimum(cond, CONDITION_CAP), CONDITION_CAP)
            except np.linalg.LinAlgError:  # an exactly singular matrix in the batch
                cond = kappa1(np.swapaxes(a, -1, -2))
                inv_a = np.zeros_like(a)
                ok = cond <= max_condition
                if np.any(ok):
                    inv_a[ok] = np.linalg.inv(a[ok])
            direct = cond <= max_condition
            g[...] = np.swapaxes(inv_a, -1, -2)
            valid = direct
        else:
            cond = kappa1(np.swapaxes(a, -1, -2))
            # all six components observable only when 2n > 6 and well conditioned
            valid = (cond <= max_condition) if m > 6 else np.zeros(count, dtype=bool)
    rest = ~direct
    null_part = None
    if np.any(rest):
        at_rest = np.swapaxes(a[rest], -1, -2)
        pinv, _ = truncated_pinv(at_rest, 1.0 / max_condition)
        g[rest] = pinv
        if prior is not None:
            eta = np.broadcast_to(prior, (count, 6))[rest].copy()
            eta[..., :3] *= length_scale
            null = np.eye(6) - pinv @ at_rest
            null_part = np.einsum("...ij,...j->...i", null, eta)
    g[..., :3, :] *= 1.0 / length_scale
    w = np.einsum("nij,nj->ni", g, rhs)
    if null_part is not None:
        null_part[..., :3] *= 1.0 / length_scale
        w[rest] += null_part
    return w, valid, cond, g


def sensitivity_in_unit(jx: Array, jq: Array, length_unit: float) -> tuple[Array, Array]:
    """(J_nx^T)^+ J_nq^T with every length divided by ``length_unit`` (eq. 23's matrix).

    Returns the matrix (..., 6, 3n) and kappa_1 of the scaled J_nx^T.
    """
    at = np.swapaxes(jx, -1, -2).copy()
    at[..., :, :3] /= length_unit
    jqt = np.swapaxes(jq, -1, -2) / length_unit
    pinv, _ = truncated_pinv(at, max(at.shape[-2:]) * np.finfo(float).eps)
    return pinv @ jqt, kappa1(at)
