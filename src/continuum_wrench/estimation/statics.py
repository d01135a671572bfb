"""Statics, the wrench estimate and the performance index (eqs. 13, 15-17, 22, 23).

    J_nq^T tau + J_nx^T W_e = grad E                                  (13)/(15)
    W_s = (J_nx^T)^+ (grad E - J_nq^T tau)                            (17)
    W_s = (J_nx^T)^+ (grad E - J_nq^T tau) + N eta                    (16)
    ||dW|| <= ||(J_nx^T)^+ J_nq^T||_F ||d tau||                       (22)
    chi = ||(J_nx^T)^+ J_nq^T||_F                                      (23)

Conditioning. J_nx^T mixes units (its force columns carry a length). The estimator works
with the dimensionless matrix A^T = [J_nv^T / l, J_nw^T], l = the robot's total length, and
reports ``condition`` = sigma_max / sigma_min of A^T (2-norm). When 2n == 6 and the condition
is at most ``max_condition`` eq. (17) is solved by LU; otherwise (near-straight segments,
n != 3 rank deficiency, or n > 3 redundancy) the truncated SVD pseudo-inverse
(singular values below sigma_max / max_condition are dropped) gives eq. (16), with the prior
eta filling the null space. ``valid`` is True only when all six wrench components are
observable within ``max_condition``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from continuum_wrench.estimation.kinematics import Array

#: Condition numbers are capped here so that an exactly singular case stays finite.
CONDITION_CAP = 1e16


@dataclass(frozen=True)
class EstimateResult:
    """Result of :meth:`RobotModel.estimate_wrench` (eqs. 16/17, bound of eq. 22).

    Attributes:
        wrench: (..., 6) [fx fy fz mx my mz] in N and N m, in {b1}, moment about the end-disk
            centre of segment n; the wrench the environment applies on the robot.
        valid: (...) True when eq. (17) applies (all six components observable, condition
            at most the model's ``max_condition``); False when eq. (16) with the prior was used.
        condition: (...) 2-norm condition number of the scaled J_nx^T (finite, capped).
        sensitivity: (..., 6, 3n) dW/dtau = -(J_nx^T)^+ J_nq^T in N/N and N m/N.
        tau_error_n: per-channel load-cell error (N) the bounds below were computed for.
        force_bound_n: (...) eq. (22) bound on ||df|| for that error.
        moment_bound_nm: (...) eq. (22) bound on ||dm|| for that error.
    """

    wrench: Array
    valid: Array
    condition: Array
    sensitivity: Array
    tau_error_n: Array
    force_bound_n: Array
    moment_bound_nm: Array

    @property
    def force(self) -> Array:
        """(..., 3) force part in N."""
        return self.wrench[..., :3]

    @property
    def moment(self) -> Array:
        """(..., 3) moment part in N m."""
        return self.wrench[..., 3:]

    def error_bound(self, tau_error_n: float | Array) -> tuple[Array, Array]:
        """Eq. (22) for another per-channel error: (||df|| bound in N, ||dm|| bound in N m).

        ``tau_error_n`` is the largest error of each load cell (scalar or (..., 3n)); the
        bound uses ||dtau||_2 <= ||tau_error_n||_2 and the Frobenius norms of the force and
        moment rows of the sensitivity.
        """
        return eq22_bounds(self.sensitivity, tau_error_n)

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


def condition_from_singular_values(s: Array) -> Array:
    """sigma_max / sigma_min, capped at CONDITION_CAP (s sorted descending)."""
    smax = s[..., 0]
    smin = s[..., -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(smin > smax / CONDITION_CAP, smax / np.where(smin > 0, smin, 1.0), CONDITION_CAP)
    return np.minimum(cond, CONDITION_CAP)


def truncated_pinv(a: Array, rel_tol: float) -> tuple[Array, Array]:
    """Pseudo-inverse of a (..., m, k) dropping singular values at or below rel_tol * s_max.

    Returns (pinv (..., k, m), singular values (..., min(m, k))).
    """
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    keep = s > (s[..., :1] * rel_tol)
    inv_s = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    pinv = np.swapaxes(vt, -1, -2) @ (inv_s[..., :, None] * np.swapaxes(u, -1, -2))
    return pinv, s


def solve_estimate(
    jx: Array,
    jq: Array,
    grad: Array,
    tau: Array,
    prior: Array | None,
    length_scale: float,
    max_condition: float,
) -> tuple[Array, Array, Array, Array]:
    """Batch eq. (16)/(17). Returns wrench (...,6), valid (...), condition (...), S (...,6,3n)."""
    lead = jx.shape[:-2]
    m = jx.shape[-1]  # 2n
    at = np.swapaxes(jx, -1, -2).copy()  # (..., 2n, 6)
    at[..., :, :3] /= length_scale
    jqt = np.swapaxes(jq, -1, -2)  # (..., 2n, 3n)
    rhs = grad - np.einsum("...ij,...j->...i", jqt, tau)
    b = np.concatenate([rhs[..., None], -jqt], axis=-1)  # (..., 2n, 1 + 3n)
    s = np.linalg.svd(at, compute_uv=False)
    cond = condition_from_singular_values(s)
    y = np.empty((*lead, 6, b.shape[-1]))
    # all six components observable only when 2n >= 6 and well conditioned
    valid = (cond <= max_condition) if m >= 6 else np.zeros(lead, dtype=bool)
    direct = valid if m == 6 else np.zeros(lead, dtype=bool)
    if np.any(direct):
        y[direct] = np.linalg.solve(at[direct], b[direct])
    rest = ~direct
    if np.any(rest):
        pinv, _ = truncated_pinv(at[rest], 1.0 / max_condition)
        yr = pinv @ b[rest]
        if prior is not None:
            eta = np.broadcast_to(prior, (*lead, 6))[rest].copy()
            eta[..., :3] *= length_scale
            null = np.eye(6) - pinv @ at[rest]
            yr[..., 0] += np.einsum("...ij,...j->...i", null, eta)
        y[rest] = yr
    y[..., :3, :] /= length_scale
    return y[..., 0], valid, cond, y[..., 1:]


def sensitivity_in_unit(jx: Array, jq: Array, length_unit: float) -> tuple[Array, Array]:
    """(J_nx^T)^+ J_nq^T with every length divided by ``length_unit`` (eq. 23's matrix).

    Returns the matrix (..., 6, 3n) and the singular values of the scaled J_nx^T.
    """
    at = np.swapaxes(jx, -1, -2).copy()
    at[..., :, :3] /= length_unit
    jqt = np.swapaxes(jq, -1, -2) / length_unit
    pinv, s = truncated_pinv(at, max(at.shape[-2:]) * np.finfo(float).eps)
    return pinv @ jqt, s
