"""Scalar fast path of the estimate for one configuration of a 3-segment robot.

The same equations as the vectorised path (kinematics.py, energy.py, statics.py) written
with ``math`` on Python floats for the 2x2/3x3 blocks and one LAPACK LU solve
(``dgesv``) for eq. (17); the condition number comes from LAPACK's singular values
(``dgesvd``). Used by the control loop and by replay alike, so both produce the same bits.
Gravity-on models, ill-conditioned poses and n != 3 go through the vectorised path.
Agreement with the vectorised path is a test (to ~1e-12 relative).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import lapack

from continuum_wrench.estimation import statics as _statics
from continuum_wrench.estimation.kinematics import SERIES_EPS, THETA_0, Array

if TYPE_CHECKING:
    from continuum_wrench.estimation.model import RobotModel

_C1, _S1 = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
_C2, _S2 = math.cos(4 * math.pi / 3), math.sin(4 * math.pi / 3)
_ROOT9 = 3.0


def estimate_one(
    model: RobotModel, psi: Array, tau: Array, prior: Array | None, tau_error: float
) -> _statics.EstimateResult:
    """Eq. (17) for one configuration (psi (6,), tau (9,)); see module docstring."""
    p = model.params
    if p.mass.any():
        return _squeeze(model.estimate_wrench_batch(psi, tau, prior, tau_error))
    cos, sin = math.cos, math.sin
    r = p.radius
    lengths = p.length.tolist()
    eis = p.ei.tolist()
    kappas = p.kappa.tolist()
    tcs = p.theta_c.tolist()
    ps = psi.tolist()
    ts = tau.tolist()
    # rotation of the current segment base (row-major 3x3) and position
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    jv_cols: list[tuple[float, float, float]] = []
    jw_cols: list[tuple[float, float, float]] = []
    ends: list[tuple[float, float, float]] = []
    grad: list[float] = []
    dq: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []
    for k in range(3):
        th = ps[2 * k]
        de = ps[2 * k + 1]
        L = lengths[k]
        e = th - THETA_0
        if -SERIES_EPS < e < SERIES_EPS:
            e2 = e * e
            a = -0.5 + e2 / 8.0 - e2 * e2 / 144.0 + 7.0 * e2 * e2 * e2 / 40320.0
            b = e * (-0.5 + e2 / 24.0 - e2 * e2 / 720.0)
            c = e * (-1.0 / 3.0 + e2 / 30.0 - e2 * e2 / 840.0)
            s0 = 1.0 - e2 / 6.0 + e2 * e2 / 120.0 - e2 * e2 * e2 / 5040.0
        else:
            ce, se = cos(e), sin(e)
            a = (1.0 - ce - e * se) / (e * e)
            b = (ce - 1.0) / e
            c = (e * ce - se) / (e * e)
            s0 = se / e
        cd, sd = cos(de), sin(de)
        ct, st = cos(th), sin(th)
        # local Jacobian columns (theta, delta), eq. (6)
        lv0 = (L * cd * a, -L * sd * a, L * c)
        lv1 = (-L * sd * b, -L * cd * b, 0.0)
        lw0 = (-sd, -cd, 0.0)
        lw1 = (cd * ct, -sd * ct, st - 1.0)
        for lv, lw in ((lv0, lw0), (lv1, lw1)):
            jv_cols.append((
                r00 * lv[0] + r01 * lv[1] + r02 * lv[2],
                r10 * lv[0] + r11 * lv[1] + r12 * lv[2],
                r20 * lv[0] + r21 * lv[1] + r22 * lv[2],
            ))
            jw_cols.append((
                r00 * lw[0] + r01 * lw[1] + r02 * lw[2],
                r10 * lw[0] + r11 * lw[1] + r12 * lw[2],
                r20 * lw[0] + r21 * lw[1] + r22 * lw[2],
            ))
        # end-disk position P_k = P_{k-1} + R_{k-1} p_k
        lx, ly, lz = L * cd * b, -L * sd * b, L * s0
        px += r00 * lx + r01 * ly + r02 * lz
        py += r10 * lx + r11 * ly + r12 * lz
        pz += r20 * lx + r21 * ly + r22 * lz
        ends.append((px, py, pz))
        # R_k = R_{k-1} R_loc, R_loc = Rz(-d) Ry(phi) Rz(d), cos phi = st, sin phi = ct
        v = 1.0 - st
        m00, m01, m02 = 1.0 - v * cd * cd, v * cd * sd, cd * ct
        m10, m11, m12 = v * cd * sd, 1.0 - v * sd * sd, -sd * ct
        m20, m21, m22 = -ct * cd, ct * sd, st
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
            r00 * m00 + r01 * m10 + r02 * m20,
            r00 * m01 + r01 * m11 + r02 * m21,
            r00 * m02 + r01 * m12 + r02 * m22,
            r10 * m00 + r11 * m10 + r12 * m20,
            r10 * m01 + r11 * m11 + r12 * m21,
            r10 * m02 + r11 * m12 + r12 * m22,
            r20 * m00 + r21 * m10 + r22 * m20,
            r20 * m01 + r21 * m11 + r22 * m21,
            r20 * m02 + r21 * m12 + r22 * m22,
        )
        # joint values within the segment (eq. 2 / eq. 25 reading) and eq. (14) gradient
        kap, tc = kappas[k], tcs[k]
        mag = kap * abs(e) - tc
        if mag >= 0.0:
            f = math.copysign(mag, e) if e != 0.0 else 0.0
            df = kap
        else:
            f = df = 0.0
        c0, s0_ = cd, sd
        c1, s1 = cd * _C1 - sd * _S1, sd * _C1 + cd * _S1
        c2, s2 = cd * _C2 - sd * _S2, sd * _C2 + cd * _S2
        dth = (r * c0 * df, r * c1 * df, r * c2 * df)
        dde = (-r * s0_ * f, -r * s1 * f, -r * s2 * f)
        i0 = 1.0 / (L + r * c0 * f)
        i1 = 1.0 / (L + r * c1 * f)
        i2 = 1.0 / (L + r * c2 * f)
        ei = eis[k]
        half = 0.5 * e * e * ei
        grad.append(e * ei * (1.0 / L + i0 + i1 + i2)
                    - half * (dth[0] * i0 * i0 + dth[1] * i1 * i1 + dth[2] * i2 * i2))
        grad.append(-half * (dde[0] * i0 * i0 + dde[1] * i1 * i1 + dde[2] * i2 * i2))
        dq.append((dth, dde))
    # J_nx^T, scaled: row j = [J_v[:, j] / l, J_w[:, j]] with the moment-arm term, eq. (8)
    ls = model.length_scale_m
    inv_l = 1.0 / ls
    at = np.empty((6, 6), order="F")
    for j in range(6):
        wx, wy, wz = jw_cols[j]
        ex, ey, ez = ends[j // 2]
        ax, ay, az = px - ex, py - ey, pz - ez
        vx, vy, vz = jv_cols[j]
        at[j, 0] = (vx + wy * az - wz * ay) * inv_l
        at[j, 1] = (vy + wz * ax - wx * az) * inv_l
        at[j, 2] = (vz + wx * ay - wy * ax) * inv_l
        at[j, 3] = wx
        at[j, 4] = wy
        at[j, 5] = wz
    # right-hand sides: [grad - J_q^T tau, -J_q^T]; J_q^T row (k, col) touches channels t >= k
    suffix = [[ts[3 * t + i] for i in range(3)] for t in range(3)]
    for t in (1, 0):
        for i in range(3):
            suffix[t][i] += suffix[t + 1][i]
    b = np.zeros((6, 10), order="F")
    for k in range(3):
        dth, dde = dq[k]
        sk = suffix[k]
        b[2 * k, 0] = grad[2 * k] - (dth[0] * sk[0] + dth[1] * sk[1] + dth[2] * sk[2])
        b[2 * k + 1, 0] = grad[2 * k + 1] - (dde[0] * sk[0] + dde[1] * sk[1] + dde[2] * sk[2])
        for t in range(k, 3):
            for i in range(3):
                b[2 * k, 1 + 3 * t + i] = -dth[i]
                b[2 * k + 1, 1 + 3 * t + i] = -dde[i]
    s = lapack.dgesvd(at, compute_uv=0)[1]
    cond = float(_statics.condition_from_singular_values(s))
    if cond > model.max_condition:
        res = model.estimate_wrench_batch(psi, tau, prior, tau_error)
        return _squeeze(res)
    _, _, y, info = lapack.dgesv(at, b)
    if info != 0:  # exactly singular despite the SVD check: take the SVD path
        return _squeeze(model.estimate_wrench_batch(psi, tau, prior, tau_error))
    y[:3, :] *= inv_l
    wrench = y[:, 0].copy()
    sens = y[:, 1:].copy()
    fro_f = math.sqrt(float(np.sum(sens[:3] ** 2)))
    fro_m = math.sqrt(float(np.sum(sens[3:] ** 2)))
    e_norm = abs(tau_error) * _ROOT9
    return _statics.EstimateResult(
        wrench,
        np.bool_(True),
        np.float64(cond),
        sens,
        np.float64(tau_error),
        np.float64(fro_f * e_norm),
        np.float64(fro_m * e_norm),
    )


def _squeeze(res: _statics.EstimateResult) -> _statics.EstimateResult:
    """Drop the batch axis of length 1 added by the vectorised fallback."""
    return _statics.EstimateResult(
        res.wrench[0], res.valid[0], res.condition[0], res.sensitivity[0],
        np.asarray(res.tau_error_n, float), res.force_bound_n[0], res.moment_bound_nm[0],
    )
