"""Task-space helpers of the teleop controller: rotations and damped least squares on J_nx.

The controller integrates the configuration in *bend-vector* coordinates
u_t = phi_t (cos delta_t, sin delta_t) (as ``daq.motion`` plans moves): the map from u to the
tip pose is smooth through straight segments, where psi's delta_t is undefined and the delta
columns of J_nx (eqs. 6/8) vanish. J_u = J_nx dpsi/du, with dtheta_tL/du = -(cos d, sin d) and
ddelta_t/du = (-sin d, cos d) / phi; the delta columns vanish like phi, so J_u is evaluated at
a bend of at least ``min_bend`` (in the same bending plane) where the quotient is regular.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dgesdd as _gesdd

Array = NDArray[np.float64]

__all__ = [
    "bend_floor",
    "dls",
    "jacobian_u",
    "matrix_to_quat",
    "quat_to_matrix",
    "rotation_exp",
    "rotation_log",
]


def quat_to_matrix(w: float, x: float, y: float, z: float) -> Array:
    """Rotation matrix of a (normalised here) quaternion w + xi + yj + zk."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: Array) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation matrix (Shepperd's method)."""
    t = float(r[0, 0] + r[1, 1] + r[2, 2])
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return (
            0.25 * s,
            (r[2, 1] - r[1, 2]) / s,
            (r[0, 2] - r[2, 0]) / s,
            (r[1, 0] - r[0, 1]) / s,
        )
    i = int(np.argmax([r[0, 0], r[1, 1], r[2, 2]]))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 0.0)) * 2
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    return (float((r[k, j] - r[j, k]) / s), float(q[0]), float(q[1]), float(q[2]))


def rotation_exp(w: Array) -> Array:
    """exp of the skew matrix of rotation vector w (Rodrigues)."""
    th = math.sqrt(float(w @ w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * (kx @ kx)


def rotation_log(r: Array) -> Array:
    """Rotation vector of R (the inverse of :func:`rotation_exp`, angle in [0, pi])."""
    c = max(-1.0, min(1.0, (float(r[0, 0] + r[1, 1] + r[2, 2]) - 1.0) / 2.0))
    th = math.acos(c)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if th < 1e-9:
        return 0.5 * v
    if math.pi - th < 1e-6:  # near pi: axis from the symmetric part
        m = (r + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(m)))
        axis = m[:, i] / math.sqrt(max(m[i, i], 1e-300))
        return th * axis
    return th / (2.0 * math.sin(th)) * v


def bend_floor(psi: Array, min_bend: float) -> Array:
    """psi with every segment bent at least ``min_bend`` (same bending plane)."""
    phi = np.maximum(np.pi / 2 - psi[0::2], min_bend)
    out = psi.copy()
    out[0::2] = np.pi / 2 - phi
    return out


def jacobian_u(j: Array, psi_e: Array) -> Array:
    """J_u (6, 2n) from J_nx ``j`` evaluated at ``psi_e`` = :func:`bend_floor` (psi): tip
    twist [v; w] in {b1} per bend-vector rate (module doc)."""
    delta = psi_e[1::2]
    phi = np.pi / 2 - psi_e[0::2]
    jt, jd = j[:, 0::2], j[:, 1::2]
    c, s = np.cos(delta), np.sin(delta)
    out = np.empty_like(j)
    out[:, 0::2] = -jt * c - jd * (s / phi)
    out[:, 1::2] = -jt * s + jd * (c / phi)
    return out


def dls(j: Array, xdot: Array, damping: float, threshold: float) -> tuple[Array, float]:
    """Damped least squares: argmin |J x - xdot|^2 + lambda^2 |x|^2 (Nakamura; Maciejewski).

    lambda^2 = damping^2 (1 - (sigma_min / threshold)^2) below the threshold, 0 above, so
    the solution is the exact (pseudo-)inverse away from singularities and bounded at them.
    Returns the solution and sigma_min.
    """
    u, sig, vt, info = _gesdd(j, full_matrices=0)  # LAPACK directly: 10 us against 16
    if info != 0:
        u, sig, vt = np.linalg.svd(j, full_matrices=False)
    s = sig.tolist()
    smin = s[-1]
    lam2 = damping * damping * (1.0 - (smin / threshold) ** 2) if smin < threshold else 0.0
    if lam2 > 0:
        gain = [x / (x * x + lam2) for x in s]
    else:
        gain = [1.0 / x if x > 1e-12 else 0.0 for x in s]
    return vt.T @ (np.array(gain) * (u.T @ xdot)), smin
