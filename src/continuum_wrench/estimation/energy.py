"""Elastic and gravitational potential energy and its analytic gradient (eq. 14, MODEL.md).

Elastic energy of segment t with secondary lengths L_ti = L_t + q_ti (local, corrected when
the model is corrected):  E_t = (eps^2 / 2) [E I / L + sum_i E I / L_ti]. The secondary
curvature is read as eps / L_ti (MODEL.md's reading of the ambiguous scan).

Gravity (MODEL.md): E_g = -sum_t gamma_t L_t (P_{t-1} + R_{t-1} c_t) . g, c_t the arc centroid.
The paper differentiated it numerically; here the gradient is analytic, from the centroid
Jacobians and the twist of every proximal segment.
"""

from __future__ import annotations

import numpy as np

from continuum_wrench.estimation import segment_kernel as _k
from continuum_wrench.estimation.kinematics import (
    THETA_0,
    Array,
    Params,
    Stack,
    coeff_centroid,
    local_joint_values,
)

__all__ = [
    "elastic_energy",
    "elastic_gradient",
    "gravity_energy",
    "gravity_gradient",
]


def elastic_energy(theta: Array, delta: Array, p: Params) -> Array:
    """Sum over segments of eq. (14); shape (...)."""
    eps = theta - THETA_0
    q, _, _ = local_joint_values(theta, delta, p)
    lengths = p.length[..., None] + q
    inv = 1.0 / p.length + np.sum(1.0 / lengths, axis=-1)
    return np.sum(0.5 * eps**2 * p.ei * inv, axis=-1)


def elastic_gradient(theta: Array, delta: Array, p: Params) -> tuple[Array, Array]:
    """dE/dtheta_L and dE/ddelta of eq. (14), each (..., n)
    (:func:`continuum_wrench.estimation.segment_kernel.elastic_gradient` on the arrays)."""
    eps = np.asarray(theta, dtype=np.float64) - THETA_0
    f, df = _k.effective_bend(eps, p.kappa, p.theta_c, p.smooth)
    q, dq_dth, dq_dde = _k.joint_terms(p.radius, f, df, np.cos(delta), np.sin(delta))
    return _k.elastic_gradient(eps, p.ei, p.length, q, dq_dth, dq_dde)


def _centroids(theta: Array, delta: Array, p: Params) -> tuple[Array, Array, Array]:
    """Local arc centroid c_t (..., n, 3) and its partials dc/dtheta, dc/ddelta."""
    eps = theta - THETA_0
    g1, g2, dg1, dg2 = coeff_centroid(eps)
    cd, sd = np.cos(delta), np.sin(delta)
    L = p.length
    c = np.stack([L * cd * g1, -L * sd * g1, L * g2], axis=-1)
    dc_th = np.stack([L * cd * dg1, -L * sd * dg1, L * dg2], axis=-1)
    dc_de = np.stack([-L * sd * g1, -L * cd * g1, np.zeros_like(g1)], axis=-1)
    return c, dc_th, dc_de


def gravity_energy(theta: Array, delta: Array, p: Params, frames: Stack) -> Array:
    """E_g = -sum_t gamma_t L_t (P_{t-1} + R_{t-1} c_t) . g; shape (...)."""
    c, _, _ = _centroids(theta, delta, p)
    x = frames.base_pos + np.einsum("...ij,...j->...i", frames.base_rot, c)
    m = p.mass * p.length
    return -np.sum(m * (x @ p.gravity), axis=-1)


def gravity_gradient(theta: Array, delta: Array, p: Params, frames: Stack) -> tuple[Array, Array]:
    """Analytic gradient of :func:`gravity_energy`, each (..., n): the kernel's
    (:func:`continuum_wrench.estimation.segment_kernel.gravity_gradient`) on the arrays.

    For k < t the centroid x_t moves rigidly with segment k's end disk:
    dx_t/dpsi_k = R_{k-1} J_kv + (R_{k-1} J_kw) x (x_t - P_k); for k = t only through c_t.
    """
    eps = np.asarray(theta, dtype=np.float64) - THETA_0
    cd, sd = np.cos(delta), np.sin(delta)
    rot, end, jv, jw = frames.base_rot, frames.end_pos, frames.jv, frames.jw
    n = eps.shape[-1]
    m = p.mass * p.length
    g = p.gravity
    grads = _k.gravity_gradient(
        [(eps[..., t], cd[..., t], sd[..., t]) for t in range(n)],
        [tuple(rot[..., t, i, j] for j in range(3) for i in range(3)) for t in range(n)],
        [(end[..., t, 0], end[..., t, 1], end[..., t, 2]) for t in range(n)],
        [
            tuple(a[..., t, i, col] for col in range(2) for a in (jv, jw) for i in range(3))
            for t in range(n)
        ],
        tuple(float(x) for x in p.length),
        [(float(m[t] * g[0]), float(m[t] * g[1]), float(m[t] * g[2])) for t in range(n)],
    )
    return np.stack([d[0] for d in grads], axis=-1), np.stack([d[1] for d in grads], axis=-1)
