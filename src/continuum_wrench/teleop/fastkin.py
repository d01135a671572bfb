"""Scalar kinematics of ONE configuration for the 1 kHz teleop loop (same equations, less cost).

The vectorised ``RobotModel`` methods cost 100-250 us per call on one configuration (numpy
overhead on 3x3 blocks); the controller needs the tip pose, J_nx and the joint values every
cycle. These are the same formulas (eqs. 4-10, MODEL.md) in plain ``math``; the tests check
them against ``RobotModel.tip_pose``, ``jacobian_x`` and ``joint_values`` to rounding.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from continuum_wrench.estimation.kinematics import SERIES_EPS

__all__ = ["FastKinematics"]

_BETA = 2.0 * math.pi / 3.0


def _coeffs(e: float) -> tuple[float, float, float, float]:
    """a, b, c, s0 of ``estimation.kinematics.coeff_abc`` for one eps."""
    if abs(e) < SERIES_EPS:
        e2 = e * e
        a = -0.5 + e2 / 8.0 - e2 * e2 / 144.0 + 7.0 * e2**3 / 40320.0
        b = -e / 2.0 + e * e2 / 24.0 - e * e2 * e2 / 720.0
        c = -e / 3.0 + e * e2 / 30.0 - e * e2 * e2 / 840.0
        s0 = 1.0 - e2 / 6.0 + e2 * e2 / 120.0 - e2**3 / 5040.0
        return a, b, c, s0
    ce, se = math.cos(e), math.sin(e)
    return (1.0 - ce - e * se) / (e * e), (ce - 1.0) / e, (e * ce - se) / (e * e), se / e


def _mm(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    return [
        [a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
        for i in range(3)
    ]


def _mv(a: list[list[float]], v: list[float]) -> list[float]:
    return [a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2] for i in range(3)]


class FastKinematics:
    """Tip pose, J_nx and joint values of one configuration of ``model`` (ideal joint map
    in plain math; a corrected model's joint values come from the model itself)."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.length = [float(s.length_m) for s in model.segments]
        self.n = len(self.length)
        self.radius = float(model.pitch_radius_m)
        self.ideal = not model.corrected

    def pose_and_jacobian(
        self, psi: np.ndarray, jacobian: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(R_n (3, 3), P_n (3,), J_nx (6, 2n) or None) in {b1}, eqs. (4)-(8)."""
        n = self.n
        rot = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        pos = [0.0, 0.0, 0.0]
        base_rots = []
        ends = []
        jvs = []
        jws = []
        vals = psi.tolist()
        for t in range(n):
            th, d = vals[2 * t], vals[2 * t + 1]
            length = self.length[t]
            a, b, c, s0 = _coeffs(th - math.pi / 2)
            cd, sd = math.cos(d), math.sin(d)
            ct, st = math.cos(th), math.sin(th)
            cphi, sphi = st, ct
            v = 1.0 - cphi
            r_loc = [
                [1.0 - v * cd * cd, v * cd * sd, cd * sphi],
                [v * cd * sd, 1.0 - v * sd * sd, -sd * sphi],
                [-sphi * cd, sphi * sd, cphi],
            ]
            p_loc = [length * cd * b, -length * sd * b, length * s0]
            base_rots.append(rot)
            if jacobian:
                jvs.append(
                    (
                        [length * cd * a, -length * sd * a, length * c],
                        [-length * sd * b, -length * cd * b, 0.0],
                    )
                )
                jws.append(([-sd, -cd, 0.0], [cd * ct, -sd * ct, st - 1.0]))
            dp = _mv(rot, p_loc)
            pos = [pos[0] + dp[0], pos[1] + dp[1], pos[2] + dp[2]]
            ends.append(pos)
            rot = _mm(rot, r_loc)
        if not jacobian:
            return np.array(rot), np.array(pos), None
        j = np.empty((6, 2 * n))
        for k in range(n):
            rk = base_rots[k]
            arm = [pos[0] - ends[k][0], pos[1] - ends[k][1], pos[2] - ends[k][2]]
            for col in range(2):
                lv = _mv(rk, jvs[k][col])
                w = _mv(rk, jws[k][col])
                # R J_v - arm^ R J_w = R J_v + w x arm
                j[0, 2 * k + col] = lv[0] + w[1] * arm[2] - w[2] * arm[1]
                j[1, 2 * k + col] = lv[1] + w[2] * arm[0] - w[0] * arm[2]
                j[2, 2 * k + col] = lv[2] + w[0] * arm[1] - w[1] * arm[0]
                j[3, 2 * k + col] = w[0]
                j[4, 2 * k + col] = w[1]
                j[5, 2 * k + col] = w[2]
        return np.array(rot), np.array(pos), j

    def joint_values(self, psi: np.ndarray) -> np.ndarray:
        """Coupled actuator displacements q (3n,), eqs. (2)/(10)."""
        if not self.ideal:
            return self.model.joint_values(psi)
        vals = psi.tolist()
        out = [0.0] * (3 * self.n)
        acc = [0.0, 0.0, 0.0]
        r = self.radius
        for t in range(self.n):
            eps = vals[2 * t] - math.pi / 2
            d = vals[2 * t + 1]
            for i in range(3):
                acc[i] += r * math.cos(d + _BETA * i) * eps
                out[3 * t + i] = acc[i]
        return np.array(out)
