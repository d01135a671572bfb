"""Kinematics of ONE configuration for the 1 kHz teleop loop, on Python floats.

The vectorised ``RobotModel`` methods cost 100-250 us per call on one configuration (numpy
overhead on 3x3 blocks); the controller needs the tip pose, J_nx and the joint values every
cycle. This is the estimator's own per-segment kernel
(:mod:`continuum_wrench.estimation.segment_kernel`, eqs. 2-10 and 25) evaluated on floats;
the tests check it against ``RobotModel.tip_pose``, ``jacobian_x`` and ``joint_values``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from continuum_wrench.estimation import segment_kernel as _k

__all__ = ["FastKinematics"]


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
