"""Kinematics of ONE configuration for the 1 kHz teleop loop, on Python floats.

The vectorised ``RobotModel`` methods cost 100-250 us per call on one configuration (numpy
overhead on 3x3 blocks); the controller needs the tip pose, J_nx and the joint values every
cycle. This is the estimator's own per-segment kernel
(:mod:`continuum_wrench.estimation.segment_kernel`, eqs. 2-10 and 25) evaluated on floats;
the tests check it against ``RobotModel.tip_pose``, ``jacobian_x`` and ``joint_values``.
The ``*_lists`` methods and the 3x3 helpers below stay on Python floats throughout (no
array in or out): the controller's motion update is built on them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from continuum_wrench.estimation import segment_kernel as _k

__all__ = [
    "IDENTITY",
    "FastKinematics",
    "Rot",
    "Vec3",
    "mat_mul",
    "mat_mul_t",
    "mat_t_vec",
    "mat_vec",
    "quat_rot",
    "rot_exp",
    "rot_log",
    "rot_of",
    "rot_quat",
]


class FastKinematics:
    """Tip pose, J_nx and joint values of one configuration of ``model`` (corrected or not:
    the joint map uses the model's kappa_t, theta_tc and correction shape)."""

    def __init__(self, model: Any) -> None:
        self.model = model
        p = model.params
        self.length = tuple(float(x) for x in p.length)
        self.n = len(self.length)
        self.radius = float(p.radius)
        self.kappa = tuple(float(x) for x in p.kappa)
        self.theta_c = tuple(float(x) for x in p.theta_c)
        self.smooth = bool(p.smooth)

    def pose_and_jacobian(
        self, psi: np.ndarray, jacobian: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(R_n (3, 3), P_n (3,), J_nx (6, 2n) or None) in {b1}, eqs. (4)-(8)."""
        ch = _k.chain([float(x) for x in psi.tolist()], self.length, True, jacobian)
        rot = np.array(ch.tip_rot).reshape(3, 3).T  # columns -> matrix
        pos = np.array(ch.tip_pos)
        if not jacobian:
            return rot, pos, None
        return rot, pos, np.array(ch.columns).T

    def joint_values(self, psi: np.ndarray) -> np.ndarray:
        """Coupled actuator displacements q (3n,), eqs. (2)/(10) (eq. 25 when corrected)."""
        vals = [float(x) for x in psi.tolist()]
        out = [0.0] * (3 * self.n)
        a0 = a1 = a2 = 0.0
        for t in range(self.n):
            eps = vals[2 * t] - _k.THETA_0
            f, df = _k.effective_bend(eps, self.kappa[t], self.theta_c[t], self.smooth)
            d = vals[2 * t + 1]
            (q0, q1, q2), _, _ = _k.joint_terms(self.radius, f, df, math.cos(d), math.sin(d))
            a0, a1, a2 = a0 + q0, a1 + q1, a2 + q2
            out[3 * t : 3 * t + 3] = (a0, a1, a2)
        return np.array(out)

    # ------------------------------------------------------------------ on lists
    def pose_lists(
        self, psi: list[float], jacobian: bool = True
    ) -> tuple[Rot, Vec3, list[tuple[float, ...]] | None]:
        """:meth:`pose_and_jacobian` on Python floats: (R_n row-major 9-tuple, P_n,
        the 2n columns of J_nx as 6-tuples, or None), eqs. (4)-(8)."""
        ch = _k.chain(psi, self.length, True, jacobian, False)
        c = ch.tip_rot  # columns of R_n, one after the other
        assert c is not None
        rot = (c[0], c[3], c[6], c[1], c[4], c[7], c[2], c[5], c[8])
        return rot, ch.tip_pos, (ch.columns if jacobian else None)  # type: ignore[return-value]

    def joint_list(self, psi: list[float]) -> list[float]:
        """:meth:`joint_values` on Python floats (a list of 3n), eqs. (2)/(10) (eq. 25)."""
        out: list[float] = []
        a0 = a1 = a2 = 0.0
        r, kappa, theta_c, smooth, th0 = self.radius, self.kappa, self.theta_c, self.smooth, _T0
        for t in range(self.n):
            f, df = _k.effective_bend(psi[2 * t] - th0, kappa[t], theta_c[t], smooth)
            d = psi[2 * t + 1]
            (q0, q1, q2), _, _ = _k.joint_terms(r, f, df, math.cos(d), math.sin(d))
            a0, a1, a2 = a0 + q0, a1 + q1, a2 + q2
            out += (a0, a1, a2)
        return out


# ---------------------------------------------------------------------- 3x3 on floats
#: a rotation matrix as a row-major 9-tuple, a 3-vector as a 3-tuple (the controller's
#: per-cycle arithmetic: numpy costs microseconds per call on arrays this small)
Rot = tuple[float, float, float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]
_T0 = _k.THETA_0
IDENTITY: Rot = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def rot_of(m: Any) -> Rot:
    """A 3x3 array (or nested sequence) as a row-major 9-tuple."""
    return tuple(float(x) for x in np.asarray(m, dtype=float).reshape(9))  # type: ignore[return-value]


def mat_mul(a: Rot, b: Rot) -> Rot:
    """a b."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6,
        a0 * b1 + a1 * b4 + a2 * b7,
        a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6,
        a3 * b1 + a4 * b4 + a5 * b7,
        a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6,
        a6 * b1 + a7 * b4 + a8 * b7,
        a6 * b2 + a7 * b5 + a8 * b8,
    )


def mat_mul_t(a: Rot, b: Rot) -> Rot:
    """a b^T."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b1 + a2 * b2,
        a0 * b3 + a1 * b4 + a2 * b5,
        a0 * b6 + a1 * b7 + a2 * b8,
        a3 * b0 + a4 * b1 + a5 * b2,
        a3 * b3 + a4 * b4 + a5 * b5,
        a3 * b6 + a4 * b7 + a5 * b8,
        a6 * b0 + a7 * b1 + a8 * b2,
        a6 * b3 + a7 * b4 + a8 * b5,
        a6 * b6 + a7 * b7 + a8 * b8,
    )


def mat_vec(a: Rot, x: float, y: float, z: float) -> Vec3:
    """a v."""
    return (
        a[0] * x + a[1] * y + a[2] * z,
        a[3] * x + a[4] * y + a[5] * z,
        a[6] * x + a[7] * y + a[8] * z,
    )


def mat_t_vec(a: Rot, x: float, y: float, z: float) -> Vec3:
    """a^T v."""
    return (
        a[0] * x + a[3] * y + a[6] * z,
        a[1] * x + a[4] * y + a[7] * z,
        a[2] * x + a[5] * y + a[8] * z,
    )


def quat_rot(w: float, x: float, y: float, z: float) -> Rot:
    """``kinematics.quat_to_matrix`` on floats (the quaternion normalised here)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def rot_quat(r: Rot) -> tuple[float, float, float, float]:
    """``kinematics.matrix_to_quat`` on floats (Shepperd's method): (w, x, y, z)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    t = r00 + r11 + r22
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    d = (r00, r11, r22)
    i = d.index(max(d))  # the first of the largest, as numpy's argmax
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(max(1.0 + r[4 * i] - r[4 * j] - r[4 * k], 0.0)) * 2
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (r[3 * j + i] + r[3 * i + j]) / s
    q[k] = (r[3 * k + i] + r[3 * i + k]) / s
    return ((r[3 * k + j] - r[3 * j + k]) / s, q[0], q[1], q[2])


def rot_exp(x: float, y: float, z: float) -> Rot:
    """``kinematics.rotation_exp`` on floats (Rodrigues)."""
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-12:
        return IDENTITY
    kx, ky, kz = x / th, y / th, z / th
    s, c1 = math.sin(th), 1 - math.cos(th)
    # I + s K + (1 - c) K^2, K^2 = k k^T - I
    return (
        1 + c1 * (kx * kx - 1),
        -s * kz + c1 * kx * ky,
        s * ky + c1 * kx * kz,
        s * kz + c1 * kx * ky,
        1 + c1 * (ky * ky - 1),
        -s * kx + c1 * ky * kz,
        -s * ky + c1 * kx * kz,
        s * kx + c1 * ky * kz,
        1 + c1 * (kz * kz - 1),
    )


def rot_log(r: Rot) -> Vec3:
    """``kinematics.rotation_log`` on floats: the rotation vector, angle in [0, pi]."""
    c = max(-1.0, min(1.0, (r[0] + r[4] + r[8] - 1.0) / 2.0))
    th = math.acos(c)
    vx, vy, vz = r[7] - r[5], r[2] - r[6], r[3] - r[1]
    if th < 1e-9:
        return (0.5 * vx, 0.5 * vy, 0.5 * vz)
    if math.pi - th < 1e-6:  # near pi: the axis from the symmetric part
        d = ((r[0] + 1.0) / 2.0, (r[4] + 1.0) / 2.0, (r[8] + 1.0) / 2.0)
        i = d.index(max(d))
        col = [(r[3 * row + i] + (1.0 if row == i else 0.0)) / 2.0 for row in range(3)]
        s = th / math.sqrt(max(d[i], 1e-300))
        return (col[0] * s, col[1] * s, col[2] * s)
    k = th / (2.0 * math.sin(th))
    return (k * vx, k * vy, k * vz)
