"""The twist estimator's fast path compiled (numba): :func:`solve_batch` (issue 15, speed).

The same equations, operations and order as ``twist._fast_solve`` (one element per segment,
a fixed Newton count, the trust region, the residual, the sensitivities and the stability
test), written as plain loops over one sample at a time: a sample's numbers depend on its
own inputs alone, so a batch gives every sample the bits it has alone (by construction; no
fastmath, so no reassociation or contraction). The linear solves are LAPACK's gesv through
numba's ``np.linalg.solve`` (scipy's LAPACK), sin/cos the C library's: where those are the
same as numpy's (the case on the reference install: every field of every sample the same
bits as the numpy path) the kernel is the numpy path's twin bit for bit; elsewhere they
agree to rounding (~1e-13 relative on a converged wrench). Which of the two ran is
``TwistModel.kernel``, a function of the installed packages: replay on the same install is
bit for bit the same as live.

Needs numba (the ``twist`` extra); ``twist.py`` imports this module only when numba does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_KI = ((0, 2, 1), (2, 0, 0), (1, 0, 0))  # skew(w) = w[_KI] * _KS, as twist._KI/_KS
_KS = ((0.0, -1.0, 1.0), (1.0, 0.0, -1.0), (-1.0, 1.0, 0.0))


@njit(cache=True)
def _nanmax_abs_scaled(x: np.ndarray, scale: np.ndarray) -> float:  # pragma: no cover
    """max_i |x_i| scale_i, NaN if any term is (np.max's)."""
    m = abs(x[0]) * scale[0]
    nan = m != m
    for i in range(1, x.shape[0]):
        v = abs(x[i]) * scale[i]
        if v != v:
            nan = True
        elif v > m:
            m = v
    return math.nan if nan else m


@njit(cache=True)
def _local(
    u0: float,
    u1: float,
    u2: float,
    ls: float,
    r: float,
    rsa: np.ndarray,
    rca: np.ndarray,
    tsum: np.ndarray,
    seg: int,
    ser: np.ndarray,
    rot: np.ndarray,
    pos: np.ndarray,
    dpdu: np.ndarray,
    wloc: np.ndarray,
    jqt: np.ndarray,
    cc: np.ndarray,
    dl: np.ndarray,
) -> None:  # pragma: no cover
    """A segment's own terms at curvature (u0, u1, u2), as ``twist._fast_local``: rot (3, 3),
    pos (3,), dpdu (3, 3), wloc (3, 3), jqt (3,), the helix factors cc (3 backbones) and
    dl (3 vars, 3 backbones); tsum (3 backbones, 3 segments), ``seg`` its column."""
    w = (u0 * ls, u1 * ls, u2 * ls)
    t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if t2 < 1e-4:
        a_ = ser[0, 0] + t2 * (ser[0, 1] + t2 * ser[0, 2])
        b_ = ser[1, 0] + t2 * (ser[1, 1] + t2 * ser[1, 2])
        c_ = ser[2, 0] + t2 * (ser[2, 1] + t2 * ser[2, 2])
        db = ser[3, 0] + t2 * (ser[3, 1] + t2 * ser[3, 2])
        dc = ser[4, 0] + t2 * (ser[4, 1] + t2 * ser[4, 2])
    else:
        t = math.sqrt(t2)
        st = math.sin(t)
        a_ = st / t
        b_ = (1.0 - math.cos(t)) / t2
        c_ = (t - st) / (t2 * t)
        t2s = 2.0 * t2
        db = (a_ - 2.0 * b_) / t2s
        dc = (b_ - 3.0 * c_) / t2s
    dgr = 1.0 - b_ * t2
    dgj = 1.0 - c_ * t2
    for i in range(3):
        for j in range(3):
            kw = w[_KI[i][j]] * _KS[i][j]
            ww = w[i] * w[j]
            rot[i, j] = a_ * kw + b_ * ww
            jl = b_ * kw + c_ * ww
            if i == j:
                rot[i, j] += dgr
                jl += dgj
            wloc[i, j] = jl * ls
            if j == 2:
                pos[i] = jl * ls
    v1 = (w[1], -w[0], 0.0)
    v2 = (w[0] * w[2], w[1] * w[2], w[2] * w[2] - t2)
    dp = dpdu  # d(J_l e3)/dw first, then times L^2 in place
    for i in range(3):
        fi = 2.0 * (db * v1[i] + dc * v2[i])
        for j in range(3):
            dp[i, j] = fi * w[j]
    dp[0, 1] += b_
    dp[1, 0] -= b_
    cz = c_ * w[2]
    dp[0, 0] += cz
    dp[1, 1] += cz
    cw0, cw1 = c_ * w[0], c_ * w[1]
    dp[0, 2] += cw0
    dp[1, 2] += cw1
    dp[2, 0] -= 2.0 * cw0
    dp[2, 1] -= 2.0 * cw1
    ls2 = ls * ls
    for i in range(3):
        for j in range(3):
            dp[i, j] = dp[i, j] * ls2
    tw = r * u2
    p0, p1, p2 = 0.0, 0.0, 0.0
    for b in range(3):
        lin = 1.0 + (u0 * rsa[b] - u1 * rca[b])
        c = math.sqrt(lin * lin + tw * tw)
        g = ls / c
        gl = g * lin
        d0 = gl * rsa[b]
        d1 = gl * -rca[b]
        d2 = g * tw * r
        cc[b] = c
        dl[0, b] = d0
        dl[1, b] = d1
        dl[2, b] = d2
        ts = tsum[b, seg]
        if b == 0:
            p0, p1, p2 = d0 * ts, d1 * ts, d2 * ts
        else:
            p0 = p0 + d0 * ts
            p1 = p1 + d1 * ts
            p2 = p2 + d2 * ts
    jqt[0] = p0
    jqt[1] = p1
    jqt[2] = p2


@njit(cache=True)
def _solve(jac: np.ndarray, b: np.ndarray) -> None:  # pragma: no cover
    """b <- jac^-1 b (LAPACK's gesv, as numpy's solve); where jac is exactly singular (a
    straight robot: eq. 16's case) pinv(jac) b, as ``twist._lin_solve``."""
    try:
        b[:, :] = np.linalg.solve(jac, b)
    except Exception:  # numba raises LinAlgError for a singular matrix
        b[:, :] = np.linalg.pinv(jac) @ b


@njit(cache=True)
def _stable(dk: np.ndarray, fd: np.ndarray) -> bool:  # pragma: no cover
    """``twist._fast_stable`` for one sample: dk (2, 3 vars, 3 segments), fd (var, segment,
    9 columns)."""
    nv = np.empty((3, 3))
    full = True
    for s in range(3):
        a0, a1, a2 = dk[0, 0, s], dk[0, 1, s], dk[0, 2, s]
        b0, b1, b2 = dk[1, 0, s], dk[1, 1, s], dk[1, 2, s]
        n0 = a1 * b2 - a2 * b1
        n1 = a2 * b0 - a0 * b2
        n2 = a0 * b1 - a1 * b0
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if not nn > 0.0:
            full = False
        d = nn if nn > 0.0 else 1.0
        nv[0, s] = n0 / d
        nv[1, s] = n1 / d
        nv[2, s] = n2 / d
    red = np.empty((3, 3))
    for si in range(3):
        for sj in range(3):
            acc = 0.0
            for vj in range(3):
                col = 3 * sj + vj
                t1 = nv[0, si] * fd[0, si, col] + nv[1, si] * fd[1, si, col]
                t1 = t1 + nv[2, si] * fd[2, si, col]
                p = t1 * nv[vj, sj]
                acc = p if vj == 0 else acc + p
            red[si, sj] = acc
    sym = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            sym[i, j] = 0.5 * (red[i, j] + red[j, i])
    red = sym
    d1 = red[0, 0]
    d2 = red[0, 0] * red[1, 1] - red[0, 1] * red[1, 0]
    d3 = (
        red[0, 0] * (red[1, 1] * red[2, 2] - red[1, 2] * red[2, 1])
        - red[0, 1] * (red[1, 0] * red[2, 2] - red[1, 2] * red[2, 0])
        + red[0, 2] * (red[1, 0] * red[2, 1] - red[1, 1] * red[2, 0])
    )
    return d1 > 0.0 and d2 > 0.0 and d3 > 0.0 and full


@njit(cache=True)
def solve_batch(
    qloc: np.ndarray,
    tau: np.ndarray,
    w_start: np.ndarray,
    ls: np.ndarray,
    r: float,
    gs: np.ndarray,
    compliance: np.ndarray,
    rnorm: np.ndarray,
    diff: np.ndarray,
    sa: np.ndarray,
    ca: np.ndarray,
    ser: np.ndarray,
    iterations: int,
    h: float,
    max_step: float,
    converged: float,
    twist_w: np.ndarray,
    curv: np.ndarray,
    sens: np.ndarray,
    msens: np.ndarray,
    resid: np.ndarray,
    stable: np.ndarray,
    ok: np.ndarray,
) -> None:  # pragma: no cover
    """Newton for every sample i from the bends of qloc[i] (3 segments, 3 backbones: local,
    uncorrected-equivalent, less the backbones' strain) and the wrench w_start[i] (6,);
    tau[i] (3 segments, 3 backbones). Constants: segment lengths ls (3,), pitch radius r,
    gs (component, segment) = (EI, EI, GJ) L, compliance (3,), rnorm (15,) the residual's
    scales, diff (2, 3) the differential combinations, sa/ca (3,) the backbones' sin/cos,
    ser (5, 3) the small-angle series. Writes twist_w (N, 6), curv (N, 3 segments,
    3 components), sens/msens (N, 6, 9), resid, stable and ok (N,) (ok: stable and
    converged)."""
    rsa = np.empty(3)
    rca = np.empty(3)
    for b in range(3):
        rsa[b] = r * sa[b]
        rca[b] = r * ca[b]
    dd = np.empty((2, 3))
    for c in range(2):
        for b in range(3):
            dd[c, b] = diff[c, b] / r
    # scratch, every entry written before it is read for each sample
    u = np.empty((3, 3))  # (component, segment)
    w = np.empty(6)
    tsum = np.empty((3, 3))  # (backbone, segment)
    rot = np.empty((3, 4, 3, 3))  # segment, own point (u, u + h e_c), ...
    pos = np.empty((3, 4, 3))
    dpdu = np.empty((3, 4, 3, 3))
    wloc = np.empty((3, 4, 3, 3))
    jqt = np.empty((3, 4, 3))
    cc = np.empty((3, 4, 3))
    dl = np.empty((3, 4, 3, 3))
    stat = np.empty((3, 3, 10))  # (var, segment, point)
    jx = np.empty((6, 9))
    dk = np.empty((2, 3, 3))
    fd = np.empty((3, 3, 9))
    f = np.empty(15)
    jac = np.empty((15, 15))
    rhs = np.empty((15, 1))
    rbs = np.empty((3, 3, 3))  # (segment, i, j) base rotations
    lever = np.empty((3, 3))  # (segment, i)
    f_ = np.empty(3)
    mom = np.empty(3)
    m_ = np.empty(3)
    big = np.empty((15, 18))
    om = np.empty(3)
    for n in range(qloc.shape[0]):
        for s in range(3):
            lr = ls[s] * r
            sx = qloc[n, s, 0] * sa[0] + qloc[n, s, 1] * sa[1] + qloc[n, s, 2] * sa[2]
            cx = qloc[n, s, 0] * ca[0] + qloc[n, s, 1] * ca[1] + qloc[n, s, 2] * ca[2]
            u[0, s] = (2.0 / 3.0) * sx / lr
            u[1, s] = (-2.0 / 3.0) * cx / lr
            u[2, s] = 0.0
        for i in range(6):
            w[i] = w_start[n, i]
        for b in range(3):
            tsum[b, 2] = tau[n, 2, b]
            tsum[b, 1] = tau[n, 1, b] + tsum[b, 2]
            tsum[b, 0] = tau[n, 0, b] + tsum[b, 1]
        for _ in range(iterations):
            # each segment's own terms at u and its 3 forward differences
            for s in range(3):
                for q in range(4):
                    v0 = u[0, s] + (h if q == 1 else 0.0)
                    v1 = u[1, s] + (h if q == 2 else 0.0)
                    v2 = u[2, s] + (h if q == 3 else 0.0)
                    _local(
                        v0, v1, v2, ls[s], r, rsa, rca, tsum, s, ser,
                        rot[s, q], pos[s, q], dpdu[s, q], wloc[s, q], jqt[s, q],
                        cc[s, q], dl[s, q],
                    )  # fmt: skip
            # the 10 points: 0 unperturbed, 1 + 3 s + c perturbs component c of segment s
            for p in range(10):
                qs0 = 1 + (p - 1) % 3 if p > 0 and (p - 1) // 3 == 0 else 0
                qs1 = 1 + (p - 1) % 3 if p > 0 and (p - 1) // 3 == 1 else 0
                qs2 = 1 + (p - 1) % 3 if p > 0 and (p - 1) // 3 == 2 else 0
                r1 = rot[0, qs0]
                r1b = rot[1, qs1]
                pe0 = pos[0, qs0]
                pb1 = pos[1, qs1]
                pb2 = pos[2, qs2]
                for i in range(3):
                    for j in range(3):
                        rbs[0, i, j] = 1.0 if i == j else 0.0
                        rbs[1, i, j] = r1[i, j]
                        v = r1[i, 0] * r1b[0, j] + r1[i, 1] * r1b[1, j]
                        rbs[2, i, j] = v + r1[i, 2] * r1b[2, j]
                for i in range(3):
                    pe1 = pe0[i] + r1[i, 0] * pb1[0] + r1[i, 1] * pb1[1] + r1[i, 2] * pb1[2]
                    tip = pe1 + rbs[2, i, 0] * pb2[0] + rbs[2, i, 1] * pb2[1]
                    tip = tip + rbs[2, i, 2] * pb2[2]
                    lever[0, i] = tip - pe0[i]
                    lever[1, i] = tip - pe1
                    lever[2, i] = 0.0
                for s in range(3):
                    qq = qs0 if s == 0 else (qs1 if s == 1 else qs2)
                    for j in range(3):
                        f_[j] = rbs[s, 0, j] * w[0] + rbs[s, 1, j] * w[1] + rbs[s, 2, j] * w[2]
                    lv = lever[s]
                    mom[0] = w[3] + (lv[1] * w[2] - lv[2] * w[1])
                    mom[1] = w[4] + (lv[2] * w[0] - lv[0] * w[2])
                    mom[2] = w[5] + (lv[0] * w[1] - lv[1] * w[0])
                    for j in range(3):
                        m_[j] = rbs[s, 0, j] * mom[0] + rbs[s, 1, j] * mom[1]
                        m_[j] = m_[j] + rbs[s, 2, j] * mom[2]
                    dps = dpdu[s, qq]
                    wls = wloc[s, qq]
                    for v in range(3):
                        gw = dps[0, v] * f_[0] + dps[1, v] * f_[1] + dps[2, v] * f_[2]
                        gw = gw + (wls[0, v] * m_[0] + wls[1, v] * m_[1] + wls[2, v] * m_[2])
                        upv = u[v, s] + (h if p == 1 + 3 * s + v else 0.0)
                        stat[v, s, p] = gs[v, s] * upv - jqt[s, qq, v] - gw
                if p == 0:  # J_x (the twist of the tip per du) at u
                    for s in range(3):
                        wls = wloc[s, 0]
                        dps = dpdu[s, 0]
                        lv = lever[s]
                        for v in range(3):
                            for i in range(3):
                                o = rbs[s, i, 0] * wls[0, v] + rbs[s, i, 1] * wls[1, v]
                                om[i] = o + rbs[s, i, 2] * wls[2, v]
                            for i in range(3):
                                vv = rbs[s, i, 0] * dps[0, v] + rbs[s, i, 1] * dps[1, v]
                                vv = vv + rbs[s, i, 2] * dps[2, v]
                                i1, i2 = (i + 1) % 3, (i + 2) % 3
                                vv = vv + (om[i1] * lv[i2] - om[i2] * lv[i1])
                                jx[i, 3 * s + v] = vv
                                jx[3 + i, 3 * s + v] = om[i]
            # the Newton system (rows: 6 kinematic (segment, combination), 9 statics)
            for i in range(15):
                for j in range(15):
                    jac[i, j] = 0.0
            for s in range(3):
                e0 = ls[s] * (cc[s, 0, 0] - 1.0) - qloc[n, s, 0]
                e1 = ls[s] * (cc[s, 0, 1] - 1.0) - qloc[n, s, 1]
                e2 = ls[s] * (cc[s, 0, 2] - 1.0) - qloc[n, s, 2]
                dls = dl[s, 0]
                for c in range(2):
                    f[2 * s + c] = dd[c, 0] * e0 + dd[c, 1] * e1 + dd[c, 2] * e2
                    for v in range(3):
                        x = dd[c, 0] * dls[v, 0] + dd[c, 1] * dls[v, 1]
                        x = x + dd[c, 2] * dls[v, 2]
                        dk[c, v, s] = x
                        jac[2 * s + c, 3 * s + v] = x
                for v in range(3):
                    for j in range(9):
                        x = (stat[v, s, 1 + j] - stat[v, s, 0]) / h
                        fd[v, s, j] = x
                        jac[6 + 3 * s + v, j] = x
                    f[6 + 3 * s + v] = stat[v, s, 0]
            for row in range(6):
                for col in range(9):
                    jac[6 + col, 9 + row] = -jx[row, col]
            for i in range(15):
                rhs[i, 0] = -f[i]
            _solve(jac, rhs)
            turn = abs(rhs[0, 0]) * ls[0]
            nan = turn != turn
            for s in range(3):
                for c in range(3):
                    x = abs(rhs[3 * s + c, 0]) * ls[s]
                    if x != x:
                        nan = True
                    elif x > turn:
                        turn = x
            if nan:
                scale = math.nan
            else:
                scale = min(1.0, max_step / max(turn, 1e-300))
            for s in range(3):
                for c in range(3):
                    u[c, s] = u[c, s] + scale * rhs[3 * s + c, 0]
            for i in range(6):
                w[i] = w[i] + scale * rhs[9 + i, 0]
        # dW/dtau and dW/d(log stiffness) from the last Newton matrix
        for i in range(15):
            for j in range(18):
                big[i, j] = 0.0
        for e in range(3):
            for t in range(e, 3):
                for v in range(3):
                    for b in range(3):
                        big[6 + 3 * e + v, 3 * t + b] = dl[e, 0, v, b]  # -(dF/dtau) = -(-dl)
            big[6 + 3 * e, 9 + e] = -(u[0, e] * gs[0, e])
            big[7 + 3 * e, 9 + e] = -(u[1, e] * gs[1, e])
            big[8 + 3 * e, 9 + 3 + e] = -(u[2, e] * gs[2, e])
        for t in range(3):
            ct0 = compliance[t] * tau[n, t, 0]
            ct1 = compliance[t] * tau[n, t, 1]
            ct2 = compliance[t] * tau[n, t, 2]
            for c in range(2):
                dc = (diff[c, 0] * ct0 + diff[c, 1] * ct1 + diff[c, 2] * ct2) / r
                for b in range(3):
                    x = diff[c, b] * compliance[t] / r
                    big[2 * t + c, 3 * t + b] = -(0.0 + x)
                    if t + 1 < 3:
                        big[2 * t + 2 + c, 3 * t + b] = -(0.0 - x)
                big[2 * t + c, 9 + 6 + t] = -(0.0 + dc)
                if t + 1 < 3:
                    big[2 * t + 2 + c, 9 + 6 + t] = -(0.0 - dc)
        _solve(jac, big)
        for i in range(6):
            for j in range(9):
                sens[n, i, j] = big[9 + i, j]
                msens[n, i, j] = big[9 + i, 9 + j]
        res = _nanmax_abs_scaled(f, rnorm)
        resid[n] = res
        st = _stable(dk, fd)
        stable[n] = st
        ok[n] = st and res < converged
        for i in range(6):
            twist_w[n, i] = w[i]
        for s in range(3):
            for c in range(3):
                curv[n, s, c] = u[c, s]


# ---------------------------------------------------------------------------------------
# More than one element per segment: the reference Newton compiled (``solve_batch_pieces``).


@njit(cache=True)
def _lu(a: np.ndarray, piv: np.ndarray) -> bool:  # pragma: no cover
    """a <- its LU factors with partial pivoting (LAPACK's getrf, unblocked), the row of
    each step in piv; False where a pivot is exactly zero (a singular matrix)."""
    n = a.shape[0]
    for c in range(n):
        p = c
        mx = abs(a[c, c])
        for i in range(c + 1, n):
            x = abs(a[i, c])
            if x > mx:
                mx = x
                p = i
        piv[c] = p
        if p != c:
            for j in range(n):
                t = a[c, j]
                a[c, j] = a[p, j]
                a[p, j] = t
        d = a[c, c]
        if d == 0.0:
            return False
        for i in range(c + 1, n):
            a[i, c] = a[i, c] / d
        for i in range(c + 1, n):
            li = a[i, c]
            if li != 0.0:
                for j in range(c + 1, n):
                    a[i, j] = a[i, j] - li * a[c, j]
    return True


@njit(cache=True)
def _lu_solve(a: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:  # pragma: no cover
    """b <- A^-1 b for the factors of :func:`_lu` (b (n, k))."""
    n = a.shape[0]
    k = b.shape[1]
    for c in range(n):
        p = piv[c]
        if p != c:
            for j in range(k):
                t = b[c, j]
                b[c, j] = b[p, j]
                b[p, j] = t
    for i in range(1, n):
        for c in range(i):
            li = a[i, c]
            if li != 0.0:
                for j in range(k):
                    b[i, j] = b[i, j] - li * b[c, j]
    for i in range(n - 1, -1, -1):
        for c in range(i + 1, n):
            ui = a[i, c]
            if ui != 0.0:
                for j in range(k):
                    b[i, j] = b[i, j] - ui * b[c, j]
        d = a[i, i]
        for j in range(k):
            b[i, j] = b[i, j] / d


@njit(cache=True)
def _stable_general(
    jac: np.ndarray, pc: int, z: np.ndarray, red: np.ndarray
) -> bool:  # pragma: no cover
    """``twist._stable`` for one sample: the statics Jacobian jac[6:, :m] positive definite
    (its symmetric part) on the null space of the kinematic rows jac[:6, :m], and those rows
    of full rank. The kinematic rows are block diagonal (segment t's two rows touch its own
    elements' 3 pc columns), so a basis of the null space is per segment: for each of its
    columns but the two of its largest 2 x 2 minor (zero: rank deficient, unstable), that
    column less its share of those two (not the reference's orthonormal basis from the SVD:
    positive definiteness does not depend on the basis). Positive definite: Cholesky's
    pivots all positive (the reference: the eigenvalues). z (m - 6, 3) and red (m - 6,
    m - 6) scratch."""
    nc = 3 * pc
    m = 3 * nc
    k = 0
    zi = np.empty((m - 6, 3), dtype=np.int64)
    for t in range(3):
        c0 = t * nc
        best = 0.0
        ba, bb = -1, -1
        for a in range(nc):
            for b in range(a + 1, nc):
                x = jac[2 * t, c0 + a] * jac[2 * t + 1, c0 + b]
                x = x - jac[2 * t, c0 + b] * jac[2 * t + 1, c0 + a]
                if abs(x) > best:
                    best = abs(x)
                    ba, bb = a, b
        if not best > 0.0:
            return False
        m00, m01 = jac[2 * t, c0 + ba], jac[2 * t, c0 + bb]
        m10, m11 = jac[2 * t + 1, c0 + ba], jac[2 * t + 1, c0 + bb]
        det = m00 * m11 - m01 * m10
        for j in range(nc):
            if j == ba or j == bb:
                continue
            k0, k1 = jac[2 * t, c0 + j], jac[2 * t + 1, c0 + j]
            zi[k, 0] = c0 + j
            zi[k, 1] = c0 + ba
            zi[k, 2] = c0 + bb
            z[k, 0] = 1.0
            z[k, 1] = -(m11 * k0 - m01 * k1) / det
            z[k, 2] = -(m00 * k1 - m10 * k0) / det
            k += 1
    nr = m - 6
    for p in range(nr):
        for q in range(nr):
            acc = 0.0
            for a in range(3):
                ra = 6 + zi[p, a]
                for b in range(3):
                    acc = acc + z[p, a] * jac[ra, zi[q, b]] * z[q, b]
            red[p, q] = acc
    for p in range(nr):
        for q in range(p + 1):
            x = 0.5 * (red[p, q] + red[q, p])
            red[p, q] = x
    for j in range(nr):  # Cholesky on the lower triangle, in place
        d = red[j, j]
        for c in range(j):
            d = d - red[j, c] * red[j, c]
        if not d > 0.0:  # also NaN
            return False
        d = math.sqrt(d)
        red[j, j] = d
        for i in range(j + 1, nr):
            x = red[i, j]
            for c in range(j):
                x = x - red[i, c] * red[j, c]
            red[i, j] = x / d
    return True


@njit(cache=True)
def _chain(
    start: int,
    pert: int,
    qp: int,
    rot: np.ndarray,
    pos: np.ndarray,
    rb: np.ndarray,
    pe: np.ndarray,
) -> None:  # pragma: no cover
    """The element chain from element ``start`` on: base rotations rb (ne, 3, 3) and end
    positions pe (ne, 3) in {b1}, element j at its own point qp if j == pert else at u (0);
    the entries before ``start`` (and rb[start]) are the caller's (unchanged)."""
    ne = rb.shape[0]
    for j in range(start, ne):
        q = qp if j == pert else 0
        pj = pos[j, q]
        rj = rb[j]
        if j == 0:
            for i in range(3):
                pe[0, i] = pj[i]
        else:
            for i in range(3):
                pe[j, i] = pe[j - 1, i] + (rj[i, 0] * pj[0] + rj[i, 1] * pj[1] + rj[i, 2] * pj[2])
        if j + 1 < ne:
            ro = rot[j, q]
            for i in range(3):
                for c in range(3):
                    v = rj[i, 0] * ro[0, c] + rj[i, 1] * ro[1, c]
                    rb[j + 1, i, c] = v + rj[i, 2] * ro[2, c]


@njit(cache=True)
def _statics(
    pert: int,
    qp: int,
    u: np.ndarray,
    h: float,
    w: np.ndarray,
    gs: np.ndarray,
    rb: np.ndarray,
    pe: np.ndarray,
    dpdu: np.ndarray,
    wloc: np.ndarray,
    jqt: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover
    """The statics residual (ne, 3) dE/du - J_q^T tau - J_x^T W of every element at the
    point where element ``pert``'s curvature component qp - 1 is u's + h (pert < 0: at u):
    J_x^T W as f_j . dp_j/du + m_j . dw_j/du, f_j = Rb_j^T W_f, m_j = Rb_j^T (W_m +
    (tip - p_j) x W_f) (``twist._fast_eval``'s, per element)."""
    ne = rb.shape[0]
    tip0, tip1, tip2 = pe[ne - 1, 0], pe[ne - 1, 1], pe[ne - 1, 2]
    for j in range(ne):
        q = qp if j == pert else 0
        rj = rb[j]
        l0, l1, l2 = tip0 - pe[j, 0], tip1 - pe[j, 1], tip2 - pe[j, 2]
        mo0 = w[3] + (l1 * w[2] - l2 * w[1])
        mo1 = w[4] + (l2 * w[0] - l0 * w[2])
        mo2 = w[5] + (l0 * w[1] - l1 * w[0])
        f0 = rj[0, 0] * w[0] + rj[1, 0] * w[1] + rj[2, 0] * w[2]
        f1 = rj[0, 1] * w[0] + rj[1, 1] * w[1] + rj[2, 1] * w[2]
        f2 = rj[0, 2] * w[0] + rj[1, 2] * w[1] + rj[2, 2] * w[2]
        m0 = rj[0, 0] * mo0 + rj[1, 0] * mo1 + rj[2, 0] * mo2
        m1 = rj[0, 1] * mo0 + rj[1, 1] * mo1 + rj[2, 1] * mo2
        m2 = rj[0, 2] * mo0 + rj[1, 2] * mo1 + rj[2, 2] * mo2
        dps = dpdu[j, q]
        wls = wloc[j, q]
        for v in range(3):
            gw = dps[0, v] * f0 + dps[1, v] * f1 + dps[2, v] * f2
            gw = gw + (wls[0, v] * m0 + wls[1, v] * m1 + wls[2, v] * m2)
            upv = u[v, j] + (h if (j == pert and v == qp - 1) else 0.0)
            out[j, v] = gs[v, j] * upv - jqt[j, q, v] - gw


@njit(cache=True)
def solve_batch_pieces(
    qloc: np.ndarray,
    tau: np.ndarray,
    w_start: np.ndarray,
    lseg: np.ndarray,
    pieces: int,
    r: float,
    gs: np.ndarray,
    compliance: np.ndarray,
    rnorm: np.ndarray,
    diff: np.ndarray,
    sa: np.ndarray,
    ca: np.ndarray,
    ser: np.ndarray,
    iterations: int,
    h: float,
    max_step: float,
    converged: float,
    twist_w: np.ndarray,
    curv: np.ndarray,
    sens: np.ndarray,
    msens: np.ndarray,
    resid: np.ndarray,
    stable: np.ndarray,
    ok: np.ndarray,
) -> None:  # pragma: no cover
    """:func:`solve_batch` for ``pieces`` constant-strain elements per segment (ne = 3
    pieces elements, element e in segment e // pieces, of length lseg / pieces): the
    reference Newton (``TwistModel._solve_from`` and ``_newton_system``: the same equations,
    unknowns, forward-difference Newton matrix, trust region, residual, sensitivities and
    stability test) one sample at a time. Inputs as :func:`solve_batch`; gs (component,
    element) = (EI, EI, GJ) L_e, rnorm (6 + 3 ne,) the residual's scales per element. Its
    statics are ``solve_batch``'s (``twist._fast_eval``'s) per element, the chain's
    products in another order than the reference's numpy: it agrees with the reference to
    rounding, not bit for bit; curv (N, 3 segments, 3) the mean over a segment's elements."""
    pc = pieces
    ne = 3 * pc
    m = 3 * ne
    nn = 6 + m
    rsa = np.empty(3)
    rca = np.empty(3)
    for b in range(3):
        rsa[b] = r * sa[b]
        rca[b] = r * ca[b]
    dd = np.empty((2, 3))
    for c in range(2):
        for b in range(3):
            dd[c, b] = diff[c, b] / r
    le = np.empty(ne)
    for e in range(ne):
        le[e] = lseg[e // pc] / pc
    u = np.empty((3, ne))  # (component, element)
    w = np.empty(6)
    tsum = np.empty((3, 3))  # (backbone, segment)
    rot = np.empty((ne, 4, 3, 3))  # element, own point (u, u + h e_c), ...
    pos = np.empty((ne, 4, 3))
    dpdu = np.empty((ne, 4, 3, 3))
    wloc = np.empty((ne, 4, 3, 3))
    jqt = np.empty((ne, 4, 3))
    cc = np.empty((ne, 4, 3))
    dl = np.empty((ne, 4, 3, 3))
    rb0 = np.empty((ne, 3, 3))
    pe0 = np.empty((ne, 3))
    st0 = np.empty((ne, 3))
    om = np.empty((ne, 3, 3))  # (element, var, i): its angular velocity per du in {b1}
    fl = np.empty((ne, 3))
    ml = np.empty((ne, 3))
    rho = np.empty((ne, 3))
    jxt = np.empty((m, 6))  # J_x^T
    tw3 = np.empty(6)
    dw = np.empty(6)
    f = np.empty(nn)
    jac = np.empty((nn, nn))
    lu = np.empty((nn, nn))
    piv = np.empty(nn, dtype=np.int64)
    rhs = np.empty((nn, 1))
    big = np.empty((nn, 18))
    zs = np.empty((m - 6, 3))
    red = np.empty((m - 6, m - 6))
    regular = True
    for n in range(qloc.shape[0]):
        for s in range(3):
            lr = lseg[s] * r
            sx = qloc[n, s, 0] * sa[0] + qloc[n, s, 1] * sa[1] + qloc[n, s, 2] * sa[2]
            cx = qloc[n, s, 0] * ca[0] + qloc[n, s, 1] * ca[1] + qloc[n, s, 2] * ca[2]
            ux = (2.0 / 3.0) * sx / lr
            uy = (-2.0 / 3.0) * cx / lr
            for e in range(s * pc, (s + 1) * pc):  # every element of a segment alike
                u[0, e] = ux
                u[1, e] = uy
                u[2, e] = 0.0
        for i in range(6):
            w[i] = w_start[n, i]
        for b in range(3):
            tsum[b, 2] = tau[n, 2, b]
            tsum[b, 1] = tau[n, 1, b] + tsum[b, 2]
            tsum[b, 0] = tau[n, 0, b] + tsum[b, 1]
        for _ in range(iterations):
            # each element's own terms at u and its 3 forward differences
            for e in range(ne):
                for q in range(4):
                    v0 = u[0, e] + (h if q == 1 else 0.0)
                    v1 = u[1, e] + (h if q == 2 else 0.0)
                    v2 = u[2, e] + (h if q == 3 else 0.0)
                    _local(
                        v0, v1, v2, le[e], r, rsa, rca, tsum, e // pc, ser,
                        rot[e, q], pos[e, q], dpdu[e, q], wloc[e, q], jqt[e, q],
                        cc[e, q], dl[e, q],
                    )  # fmt: skip
            # at u: the chain, the statics, J_x (the columns of W in the Newton matrix) and
            # per element W in its base frame (fl, ml) and the rest of the chain after it in
            # the next element's base frame (rho)
            for i in range(3):
                for c in range(3):
                    rb0[0, i, c] = 1.0 if i == c else 0.0
            _chain(0, -1, 0, rot, pos, rb0, pe0)
            _statics(-1, 0, u, h, w, gs, rb0, pe0, dpdu, wloc, jqt, st0)
            for i in range(nn):
                for j in range(nn):
                    jac[i, j] = 0.0
            tip = pe0[ne - 1]
            for e in range(ne):
                rj = rb0[e]
                wls = wloc[e, 0]
                dps = dpdu[e, 0]
                l0, l1, l2 = tip[0] - pe0[e, 0], tip[1] - pe0[e, 1], tip[2] - pe0[e, 2]
                for i in range(3):
                    fl[e, i] = rj[0, i] * w[0] + rj[1, i] * w[1] + rj[2, i] * w[2]
                    ml[e, i] = rj[0, i] * w[3] + rj[1, i] * w[4] + rj[2, i] * w[5]
                if e + 1 < ne:
                    rn = rb0[e + 1]
                    for i in range(3):
                        rho[e, i] = rn[0, i] * l0 + rn[1, i] * l1 + rn[2, i] * l2
                else:
                    rho[e, 0], rho[e, 1], rho[e, 2] = 0.0, 0.0, 0.0
                for v in range(3):
                    for i in range(3):
                        o = rj[i, 0] * wls[0, v] + rj[i, 1] * wls[1, v]
                        om[e, v, i] = o + rj[i, 2] * wls[2, v]
                    o0, o1, o2 = om[e, v, 0], om[e, v, 1], om[e, v, 2]
                    row = 6 + 3 * e + v
                    vv0 = rj[0, 0] * dps[0, v] + rj[0, 1] * dps[1, v] + rj[0, 2] * dps[2, v]
                    vv1 = rj[1, 0] * dps[0, v] + rj[1, 1] * dps[1, v] + rj[1, 2] * dps[2, v]
                    vv2 = rj[2, 0] * dps[0, v] + rj[2, 1] * dps[1, v] + rj[2, 2] * dps[2, v]
                    jxt[3 * e + v, 0] = vv0 + (o1 * l2 - o2 * l1)
                    jxt[3 * e + v, 1] = vv1 + (o2 * l0 - o0 * l2)
                    jxt[3 * e + v, 2] = vv2 + (o0 * l1 - o1 * l0)
                    jxt[3 * e + v, 3] = o0
                    jxt[3 * e + v, 4] = o1
                    jxt[3 * e + v, 5] = o2
                    for i in range(6):
                        jac[row, m + i] = -jxt[3 * e + v, i]
                    f[row] = st0[e, v]
            # the forward differences, element e's component c perturbed: the elements
            # before e see the tip moved by dt (their moment arm), those after e the
            # chain's rest turned with e (W turned back: W~ - W through J_x), e itself its
            # own terms at the point (the same differences as the reference's statics
            # evaluated there, to rounding)
            for e in range(ne):
                rj = rb0[e]
                r0, r1, r2 = rho[e, 0], rho[e, 1], rho[e, 2]
                for c in range(3):
                    q = c + 1
                    ro = rot[e, q]
                    rp0 = ro[0, 0] * r0 + ro[0, 1] * r1 + ro[0, 2] * r2
                    rp1 = ro[1, 0] * r0 + ro[1, 1] * r1 + ro[1, 2] * r2
                    rp2 = ro[2, 0] * r0 + ro[2, 1] * r1 + ro[2, 2] * r2
                    ps = pos[e, q]
                    a0, a1, a2 = ps[0] + rp0, ps[1] + rp1, ps[2] + rp2
                    col = 3 * e + c
                    # e itself: f its own base frame's W, m about its end disk moved
                    f0, f1, f2 = fl[e, 0], fl[e, 1], fl[e, 2]
                    m0 = ml[e, 0] + (rp1 * f2 - rp2 * f1)
                    m1 = ml[e, 1] + (rp2 * f0 - rp0 * f2)
                    m2 = ml[e, 2] + (rp0 * f1 - rp1 * f0)
                    dps = dpdu[e, q]
                    wls = wloc[e, q]
                    for v in range(3):
                        gw = dps[0, v] * f0 + dps[1, v] * f1 + dps[2, v] * f2
                        gw = gw + (wls[0, v] * m0 + wls[1, v] * m1 + wls[2, v] * m2)
                        upv = u[v, e] + (h if v == c else 0.0)
                        x = gs[v, e] * upv - jqt[e, q, v] - gw
                        jac[6 + 3 * e + v, col] = (x - st0[e, v]) / h
                    if e > 0:  # before e: the tip moved by dt, their moment dt x W_f
                        d0 = rj[0, 0] * a0 + rj[0, 1] * a1 + rj[0, 2] * a2
                        d1 = rj[1, 0] * a0 + rj[1, 1] * a1 + rj[1, 2] * a2
                        d2 = rj[2, 0] * a0 + rj[2, 1] * a1 + rj[2, 2] * a2
                        d0 = (pe0[e - 1, 0] + d0) - tip[0]
                        d1 = (pe0[e - 1, 1] + d1) - tip[1]
                        d2 = (pe0[e - 1, 2] + d2) - tip[2]
                        x0 = d1 * w[2] - d2 * w[1]
                        x1 = d2 * w[0] - d0 * w[2]
                        x2 = d0 * w[1] - d1 * w[0]
                        for j in range(e):
                            for v in range(3):
                                g = om[j, v, 0] * x0 + om[j, v, 1] * x1 + om[j, v, 2] * x2
                                jac[6 + 3 * j + v, col] = -g / h
                    if e + 1 < ne:  # after e: W~ = G^T W, G the turn of the rest
                        rn = rb0[e + 1]
                        for i in range(3):
                            tf = ro[0, i] * f0 + ro[1, i] * f1 + ro[2, i] * f2
                            tm = ro[0, i] * ml[e, 0] + ro[1, i] * ml[e, 1] + ro[2, i] * ml[e, 2]
                            tw3[i] = tf
                            tw3[3 + i] = tm
                        for i in range(3):
                            x = rn[i, 0] * tw3[0] + rn[i, 1] * tw3[1] + rn[i, 2] * tw3[2]
                            y = rn[i, 0] * tw3[3] + rn[i, 1] * tw3[4] + rn[i, 2] * tw3[5]
                            dw[i] = x - w[i]
                            dw[3 + i] = y - w[3 + i]
                        for rr in range(3 * (e + 1), m):
                            g = jxt[rr, 0] * dw[0] + jxt[rr, 1] * dw[1] + jxt[rr, 2] * dw[2]
                            g = g + (jxt[rr, 3] * dw[3] + jxt[rr, 4] * dw[4] + jxt[rr, 5] * dw[5])
                            jac[6 + rr, col] = -g / h
            # the kinematic rows (segment, combination): the backbones' lengths summed over
            # the segment's elements
            for s in range(3):
                ell0, ell1, ell2 = 0.0, 0.0, 0.0
                for e in range(s * pc, (s + 1) * pc):
                    ell0 = ell0 + le[e] * (cc[e, 0, 0] - 1.0)
                    ell1 = ell1 + le[e] * (cc[e, 0, 1] - 1.0)
                    ell2 = ell2 + le[e] * (cc[e, 0, 2] - 1.0)
                e0 = ell0 - qloc[n, s, 0]
                e1 = ell1 - qloc[n, s, 1]
                e2 = ell2 - qloc[n, s, 2]
                for c in range(2):
                    f[2 * s + c] = dd[c, 0] * e0 + dd[c, 1] * e1 + dd[c, 2] * e2
                    for e in range(s * pc, (s + 1) * pc):
                        dls = dl[e, 0]
                        for v in range(3):
                            x = dd[c, 0] * dls[v, 0] + dd[c, 1] * dls[v, 1]
                            jac[2 * s + c, 3 * e + v] = x + dd[c, 2] * dls[v, 2]
            for i in range(nn):
                rhs[i, 0] = -f[i]
                for j in range(nn):
                    lu[i, j] = jac[i, j]
            regular = _lu(lu, piv)
            if regular:
                _lu_solve(lu, piv, rhs)
            else:  # exactly singular (a straight robot: eq. 16's case): the pseudo-inverse
                rhs[:, :] = np.linalg.pinv(jac) @ rhs
            # trust region: no element turns by more than max_step in one iteration
            turn = abs(rhs[0, 0]) * le[0]
            nan = turn != turn
            for e in range(ne):
                for c in range(3):
                    x = abs(rhs[3 * e + c, 0]) * le[e]
                    if x != x:
                        nan = True
                    elif x > turn:
                        turn = x
            if nan:
                scale = math.nan
            else:
                scale = min(1.0, max_step / max(turn, 1e-300))
            for e in range(ne):
                for c in range(3):
                    u[c, e] = u[c, e] + scale * rhs[3 * e + c, 0]
            for i in range(6):
                w[i] = w[i] + scale * rhs[m + i, 0]
        # dW/dtau and dW/d(log stiffness) from the last Newton matrix
        for i in range(nn):
            for j in range(18):
                big[i, j] = 0.0
        for e in range(ne):
            s = e // pc
            for t in range(s, 3):
                for v in range(3):
                    for b in range(3):
                        big[6 + 3 * e + v, 3 * t + b] = dl[e, 0, v, b]  # -(dF/dtau) = -(-dl)
            big[6 + 3 * e, 9 + s] = -(u[0, e] * gs[0, e])
            big[7 + 3 * e, 9 + s] = -(u[1, e] * gs[1, e])
            big[8 + 3 * e, 9 + 3 + s] = -(u[2, e] * gs[2, e])
        for t in range(3):
            ct0 = compliance[t] * tau[n, t, 0]
            ct1 = compliance[t] * tau[n, t, 1]
            ct2 = compliance[t] * tau[n, t, 2]
            for c in range(2):
                dc = (diff[c, 0] * ct0 + diff[c, 1] * ct1 + diff[c, 2] * ct2) / r
                for b in range(3):
                    x = diff[c, b] * compliance[t] / r
                    big[2 * t + c, 3 * t + b] = -(0.0 + x)
                    if t + 1 < 3:
                        big[2 * t + 2 + c, 3 * t + b] = -(0.0 - x)
                big[2 * t + c, 9 + 6 + t] = -(0.0 + dc)
                if t + 1 < 3:
                    big[2 * t + 2 + c, 9 + 6 + t] = -(0.0 - dc)
        st = _stable_general(jac, pc, zs, red)
        if regular:  # the last Newton matrix's factors
            _lu_solve(lu, piv, big)
        else:
            big[:, :] = np.linalg.pinv(jac) @ big
        for i in range(6):
            for j in range(9):
                sens[n, i, j] = big[m + i, j]
                msens[n, i, j] = big[m + i, 9 + j]
        res = _nanmax_abs_scaled(f, rnorm)
        resid[n] = res
        stable[n] = st
        ok[n] = st and res < converged
        for i in range(6):
            twist_w[n, i] = w[i]
        for s in range(3):
            for c in range(3):
                acc = u[c, s * pc]
                for e in range(s * pc + 1, (s + 1) * pc):
                    acc = acc + u[c, e]
                curv[n, s, c] = acc / pc
