"""Static Cosserat-rod model of a multi-segment multi-backbone continuum robot.

A model-independent truth for the simulator: it is not derived from the circular-arc and
energy model of the estimator (Xu & Simaan, IEEE T-RO 2010) but from rod mechanics. See
``docs/cosserat.md`` for the derivation and its assumptions. In short, the composite
cross-section (continuous-disk) approximation of Rucker & Webster (IEEE T-RO 2011, tendon
robots) and of Orekhov, Aloi & Rucker (ICRA 2017) / Black, Till & Rucker (IEEE T-RO 2018)
for multi-backbone robots, written with the total internal wrench of the cross-section as
state (Till, Aloi & Rucker, IJRR 2019):

- the primary backbone of segment k is a Kirchhoff rod (unshearable, extensible) with the
  spacer disks as a continuous rigid cross-section; the secondary backbones slide without
  friction through the disks, so secondary backbone (t, i) carries a constant axial force
  tau_ti (positive in compression) through segments 1..t and ends on the end disk of t;
- every backbone in segment k bends with the composite's curvature, so the composite
  bending stiffness is the sum of E I over the primary of k and every secondary passing
  through k (segment k's own and the distal segments'); the torsional stiffness is the sum
  of G J (the secondaries turn with the disks), G = E / (2 (1 + nu));
- secondary backbone i of every segment sits at the body-frame offset
  x_i = r [cos (i-1) beta, sin (i-1) beta, 0] (the concentric tubes of the Table II robot,
  the numbering of eq. 2); to first order in r u its path-length rate is
  c_i = v_3 + u_x x_i,y - u_y x_i,x and its force adds the moment tau_i x_i x e_3 to the
  cross-section (the helical O((r u_z)^2) terms of a twisted segment are neglected);
- displacement control: actuator t, i pushes its backbone by q_ti (the coupled joint values
  of eq. 10, 0 = straight home pose), and the backbone is an axial spring of stiffness
  E A / l0_t over its nominal path l0_t = L_1 + .. + L_t:
  path length_ti - l0_t = q_ti - tau_ti l0_t / (E A)_t.

Equations in the base frame {b1}, s along the primary backbones (Rucker & Webster eqs. 3-4
with the total wrench N, M of the cross-section about its centre)::

    p' = v_3 R e_3,  R' = R [u]x,  N' = -gamma_k g,  M' = -p' x N
    E I_k u_x = m_x + sum tau x_i,y,  E I_k u_y = m_y - sum tau x_i,x,  G J_k u_z = m_z
    v_3 = 1 + (n_z + sum tau) / (E A)_k          (m, n: M, N in the body frame)

with p(0) = 0, R(0) = I and at the tip N(L) = F, M(L) = M_tip (the wrench the environment
applies on the end disk, about its centre). The base wrench N(0), M(0) and, for displacement
control, the 3n backbone forces are found by shooting: fixed-step RK4 (``steps_per_segment``
per segment), a forward-difference Jacobian of all unknowns in one vectorised integration,
Newton with Broyden updates, warm-started from a previous equilibrium (its Jacobian too).
Failure to converge raises :class:`~continuum_wrench.errors.ConvergenceError`.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from continuum_wrench.errors import ConvergenceError, InputError, NonFiniteError, ShapeError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.disks import check_hole_fit, segment_torsion

__all__ = [
    "BETA",
    "MAX_BISECTIONS",
    "CosseratRobot",
    "Equilibrium",
    "integration_pause",
    "pause_between_integrations",
    "solve_by_continuation",
]

Array = NDArray[np.float64]

#: An external tip wrench (6,) in {b1}, fixed or as a function of the tip pose (R, p).
WrenchLike = Array | Sequence[float] | Callable[[Array, Array], Array] | None

BETA = 2.0 * math.pi / 3.0
_HOOKS = threading.local()


@contextlib.contextmanager
def pause_between_integrations(fn: Callable[[], None]) -> Any:
    """Call ``fn`` before every integration of solves in this thread (e.g. a short sleep
    that lets the simulated board's sample thread take the GIL)."""
    old = getattr(_HOOKS, "pause", None)
    _HOOKS.pause = fn
    try:
        yield
    finally:
        _HOOKS.pause = old


def _pause() -> None:
    fn = getattr(_HOOKS, "pause", None)
    if fn is not None:
        fn()


def integration_pause() -> None:
    """Call this thread's :func:`pause_between_integrations` hook, if any (for the solvers
    of other truths, e.g. ``sim_backend.rods``)."""
    _pause()


#: Broyden updates in one solve after which the Jacobian kept for the next warm start is
#: recomputed at the solution
_STALE_AFTER = 4
_ANGLES = [BETA * i for i in range(3)]


def _rhs(kc, r11, r12, r13, r21, r22, r23, r31, r32, r33, mm1, mm2, mm3, nn1, nn2, nn3):
    """Derivatives of [p, R (row-major), M, backbone path lengths] (module doc); floats or
    arrays alike. kc = (sa, sb, st, 1/EI, 1/GJ, 1/EA, x_1..3,x, x_1..3,y) of the segment."""
    sa, sb, st, iei, igj, iea, a0, a1, a2, b0, b1, b2 = kc
    mx = r11 * mm1 + r21 * mm2 + r31 * mm3
    my = r12 * mm1 + r22 * mm2 + r32 * mm3
    mz = r13 * mm1 + r23 * mm2 + r33 * mm3
    nz = r13 * nn1 + r23 * nn2 + r33 * nn3
    ux = (mx + sb) * iei
    uy = (my - sa) * iei
    uz = mz * igj
    v3 = 1.0 + (nz + st) * iea
    dp1, dp2, dp3 = v3 * r13, v3 * r23, v3 * r33
    return (
        dp1,
        dp2,
        dp3,
        r12 * uz - r13 * uy,
        r13 * ux - r11 * uz,
        r11 * uy - r12 * ux,
        r22 * uz - r23 * uy,
        r23 * ux - r21 * uz,
        r21 * uy - r22 * ux,
        r32 * uz - r33 * uy,
        r33 * ux - r31 * uz,
        r31 * uy - r32 * ux,
        dp3 * nn2 - dp2 * nn3,
        dp1 * nn3 - dp3 * nn1,
        dp2 * nn1 - dp1 * nn2,
        v3 + ux * b0 - uy * a0,
        v3 + ux * b1 - uy * a1,
        v3 + ux * b2 - uy * a2,
    )


def _rhs_helix(kc, r11, r12, r13, r21, r22, r23, r31, r32, r33, mm1, mm2, mm3, nn1, nn2, nn3):
    """:func:`_rhs` for the physically valid model (``hole_fit`` given; docs/cosserat.md).

    kc = (T_1..3, E I_p, E I_a, G J_p, G J_a, 1/EA, x_1..3,x, x_1..3,y, rho^2): T_i the
    summed force of the backbones at angle i; E I_p the central backbone's, E I_a the sum
    over the secondaries at one angle; G J_p the central backbone's plus the holes' S-bend
    term, G J_a the secondaries' (at one angle) that the holes make turn with the disks.

    Backbone i's unit tangent in the body frame is t_i = (-u_z x_i,y, u_z x_i,x, l_i) / c_i
    with l_i = v_3 + u_x x_i,y - u_y x_i,x and c_i = sqrt(l_i^2 + rho^2 u_z^2), its
    path-length rate (a helix for rho = r; tight holes S-bend the spans between disks,
    rho^2 = (1 + hole_fit / 5) r^2). The secondaries bend and twist with the disks on their
    own arcs, curvature u / c_i per their own length, so their energy per length of the
    primary is u^T K_a u / (2 c_i): their stiffness is K_a / c_i and, as c_i depends on the
    shape, each adds W_i = u^T K_a u / (2 c_i^2) to its force (the configurational force
    of a rod sliding through the disks). With F_i = T_i + W_i:

        (E I_p + sum E I_a / c_i) u_x = m_x + sum F_i x_i,y cos a_i     (u_y: -x_i,x)
        (G J_p + sum (G J_a - rho^2 F_i) / c_i) u_z = m_z             (the tension torque)
        v_3 = 1 + (n_z + sum F_i cos a_i) / E A,   cos a_i = l_i / c_i

    The implicit c_i, cos a_i and W_i are resolved by fixed-point passes from c_i = 1,
    W_i = 0 (their change is O((r u)^2)).
    """
    t0, t1, t2, ei_p, ei_a, gj_p, gj_a, iea, a0, a1, a2, b0, b1, b2, r2 = kc
    mx = r11 * mm1 + r21 * mm2 + r31 * mm3
    my = r12 * mm1 + r22 * mm2 + r32 * mm3
    mz = r13 * mm1 + r23 * mm2 + r33 * mm3
    nz = r13 * nn1 + r23 * nn2 + r33 * nn3
    w0 = w1 = w2 = 1.0  # cos a_i
    i0 = i1 = i2 = 1.0  # 1 / c_i
    e0 = e1 = e2 = 0.0  # W_i
    for _ in range(3):
        g0, g1, g2 = t0 + e0, t1 + e1, t2 + e2
        f0, f1, f2 = g0 * w0, g1 * w1, g2 * w2
        ei = ei_p + ei_a * (i0 + i1 + i2)
        ux = (mx + f0 * b0 + f1 * b1 + f2 * b2) / ei
        uy = (my - f0 * a0 - f1 * a1 - f2 * a2) / ei
        uz = mz / (gj_p + (gj_a - r2 * g0) * i0 + (gj_a - r2 * g1) * i1 + (gj_a - r2 * g2) * i2)
        v3 = 1.0 + (nz + f0 + f1 + f2) * iea
        rz2 = r2 * uz * uz
        l0 = v3 + ux * b0 - uy * a0
        l1 = v3 + ux * b1 - uy * a1
        l2 = v3 + ux * b2 - uy * a2
        c0 = (l0 * l0 + rz2) ** 0.5
        c1 = (l1 * l1 + rz2) ** 0.5
        c2 = (l2 * l2 + rz2) ** 0.5
        i0, i1, i2 = 1.0 / c0, 1.0 / c1, 1.0 / c2
        w0, w1, w2 = l0 * i0, l1 * i1, l2 * i2
        energy = 0.5 * (ei_a * (ux * ux + uy * uy) + gj_a * uz * uz)
        e0, e1, e2 = energy * i0 * i0, energy * i1 * i1, energy * i2 * i2
    dp1, dp2, dp3 = v3 * r13, v3 * r23, v3 * r33
    return (
        dp1,
        dp2,
        dp3,
        r12 * uz - r13 * uy,
        r13 * ux - r11 * uz,
        r11 * uy - r12 * ux,
        r22 * uz - r23 * uy,
        r23 * ux - r21 * uz,
        r21 * uy - r22 * ux,
        r32 * uz - r33 * uy,
        r33 * ux - r31 * uz,
        r31 * uy - r32 * ux,
        dp3 * nn2 - dp2 * nn3,
        dp1 * nn3 - dp3 * nn1,
        dp2 * nn1 - dp1 * nn2,
        c0,
        c1,
        c2,
    )


@dataclass(frozen=True)
class Equilibrium:
    """One solved static equilibrium of the Cosserat robot.

    Attributes:
        q: actuator positions (3n,) in m (None for a force-controlled solve).
        tau: backbone forces (3n,) in N, positive in compression.
        base_wrench: total internal wrench [N(0); M(0)] (6,) of the cross-section at the
            base, N and N m (the reaction the robot's base must provide is its negative).
        wrench: the external tip wrench (6,) at the solution, about the end-disk centre.
        tip_rot, tip_pos: end-disk frame of segment n in {b1}.
        disk_rot, disk_pos: end-disk frames of every segment, (n, 3, 3) and (n, 3).
        shape: primary backbone centre line (n * steps + 1, 3), base to tip.
        lengths: path length of every secondary backbone (3n,) in m.
        iterations: Newton iterations; jacobians: finite-difference Jacobians computed.
        residual: largest scaled residual at the solution (N).
    """

    q: Array | None
    tau: Array
    base_wrench: Array
    wrench: Array
    tip_rot: Array
    tip_pos: Array
    disk_rot: Array
    disk_pos: Array
    shape: Array
    lengths: Array
    iterations: int
    jacobians: int
    residual: float
    _unknowns: Array = field(repr=False, compare=False)
    _jacobian: Array | None = field(default=None, repr=False, compare=False)

    def equivalent_psi(self) -> Array:
        """psi (2n,) of the arcs joining consecutive end-disk frames (eq. 4 inverted).

        For each segment the relative rotation R_rel = Rz(-d) Ry(phi) Rz(d) gives
        phi = atan2(|R_rel[:2, 2]|, R_rel[2, 2]) and delta = atan2(-R_rel[1, 2], R_rel[0, 2]);
        theta_L = pi/2 - phi. Twist about the segment axis is not part of psi.
        """
        n = self.disk_rot.shape[0]
        out = np.empty(2 * n)
        prev = np.eye(3)
        for k in range(n):
            rel = prev.T @ self.disk_rot[k]
            phi = math.atan2(math.hypot(rel[0, 2], rel[1, 2]), rel[2, 2])
            out[2 * k] = math.pi / 2 - phi
            out[2 * k + 1] = math.atan2(-rel[1, 2], rel[0, 2]) if phi > 1e-12 else 0.0
            prev = self.disk_rot[k]
        return out


@dataclass
class _Trajectory:
    tip_p: list[Any]
    tip_r: list[Any]
    tip_n: list[Any]
    tip_m: list[Any]
    lam: list[list[Any]]  # per segment, the 3 path-length increments
    disk_r: list[list[Any]]
    disk_p: list[list[Any]]
    shape: list[list[Any]] | None


@dataclass(frozen=True)
class CosseratRobot:
    """The composite Cosserat model of ``robot`` (geometry, E, mass per length, gravity).

    ``robot`` is a :class:`RobotModel`; its ``mass_per_length_kg_m`` is the composite's
    gamma (use ``sim_backend.plant.truth_robot`` for realistic masses, 0 = gravity off).
    Its corrections (kappa, theta_c) are not used: the rod mechanics replace them.

    Args:
        poisson_ratio: nu of the backbones (NiTi about 0.33), for G J = E I / (1 + nu).
        steps_per_segment: RK4 steps per segment.
        axial_stiffness_scale: multiplies every E A (a large value gives the inextensible
            limit in which the unloaded shape is the circular-arc model's).
        torsional_stiffness_scale: multiplies the composite G J (the torsional stiffness of
            a real multi-backbone robot depends on how the disks hold the secondaries; the
            default, the sum of the tubes' G J, is the soft end).
        tolerance_n: convergence when every scaled residual is below this (N; moments
            divided by the robot length, lengths times the backbone's E A / l0).
        max_iterations: Newton iterations before :class:`ConvergenceError`.
        hole_fit: None (default) keeps the first-order model of docs/cosserat.md
            (composite G J, no helix terms). A value in [0, 1] selects the physically valid
            model: the helix path length and tension torque of a twisted segment, the
            secondaries' bending on their own arcs (:func:`_rhs_helix`) and each
            segment's G J from the disk design
            (``sim_backend.disks``: 0 loose holes, 1 tight), times
            ``torsional_stiffness_scale``.
        disk_pitch_m: the spacer-disk pitch h for ``hole_fit`` (m).
    """

    robot: RobotModel
    poisson_ratio: float = 0.33
    steps_per_segment: int = 10
    axial_stiffness_scale: float = 1.0
    torsional_stiffness_scale: float = 1.0
    tolerance_n: float = 1e-7
    max_iterations: int = 40
    hole_fit: float | None = None
    disk_pitch_m: float = 5e-3
    _c: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise InputError(f"poisson_ratio must be in [0, 0.5), got {self.poisson_ratio!r}")
        if not (isinstance(self.steps_per_segment, int) and 1 <= self.steps_per_segment <= 1000):
            raise InputError(
                f"steps_per_segment must be an integer in 1..1000, got {self.steps_per_segment!r}"
            )
        if not (math.isfinite(self.axial_stiffness_scale) and self.axial_stiffness_scale > 0):
            raise InputError(
                f"axial_stiffness_scale must be positive, got {self.axial_stiffness_scale!r}"
            )
        if not (
            math.isfinite(self.torsional_stiffness_scale) and self.torsional_stiffness_scale > 0
        ):
            raise InputError(
                "torsional_stiffness_scale must be positive, "
                f"got {self.torsional_stiffness_scale!r}"
            )
        if not (math.isfinite(self.tolerance_n) and self.tolerance_n > 0):
            raise InputError(f"tolerance_n must be positive, got {self.tolerance_n!r}")
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise InputError(
                f"max_iterations must be a positive integer, got {self.max_iterations!r}"
            )
        if self.hole_fit is not None:
            check_hole_fit(self.hole_fit)
        segs = self.robot.segments
        n = len(segs)
        ei = [s.bending_stiffness_nm2 for s in segs]
        ea = [
            s.youngs_modulus_pa
            * math.pi
            / 4
            * (s.outer_diameter_m**2 - s.inner_diameter_m**2)
            * self.axial_stiffness_scale
            for s in segs
        ]
        lengths = [s.length_m for s in segs]
        ei_sum = [ei[k] + 3.0 * sum(ei[k:]) for k in range(n)]
        split: list[tuple[float, float, float, float]] | None = None
        if self.hole_fit is None:
            gj_sum = [
                v * self.torsional_stiffness_scale / (1.0 + self.poisson_ratio) for v in ei_sum
            ]
        else:
            torsion = segment_torsion(
                self.robot, self.hole_fit, self.disk_pitch_m, self.poisson_ratio
            )
            gj_sum = [t.effective * self.torsional_stiffness_scale for t in torsion]
            fit, scale = float(self.hole_fit), self.torsional_stiffness_scale
            # (E I_p, E I_a, G J_p, G J_a) of _rhs_helix: per angle, the secondaries' share
            split = [
                (
                    ei[k],
                    sum(ei[k:]),
                    (t.central + fit * t.s_bend) * scale,
                    fit * t.secondaries / 3.0 * scale,
                )
                for k, t in enumerate(torsion)
            ]
        path = list(np.cumsum(lengths))
        r = self.robot.pitch_radius_m
        g = tuple(float(x) for x in self.robot.gravity_m_s2)
        gamma = [s.mass_per_length_kg_m for s in segs]
        c = {
            "n": n,
            "helix": self.hole_fit is not None,
            "split": split,
            # r^2 of the helix terms; tight holes S-bend the spans, whose path is 6/5 of the
            # helix's excess length (docs/cosserat.md): (1 + hole_fit / 5) r^2
            "r2": r * r * (1.0 + (self.hole_fit or 0.0) / 5.0),
            "L": lengths,
            "total": float(sum(lengths)),
            "iEI": [1.0 / v for v in ei_sum],
            "iGJ": [1.0 / v for v in gj_sum],
            "iEA": [1.0 / v for v in ea],
            "gg": [(gamma[k] * g[0], gamma[k] * g[1], gamma[k] * g[2]) for k in range(n)],
            "a": [r * math.cos(t) for t in _ANGLES],
            "b": [r * math.sin(t) for t in _ANGLES],
            "l0": np.repeat(path, 3),
            "k_axial": np.repeat([ea[t] / path[t] for t in range(n)], 3),
            # length residuals are scaled by the nominal stiffness (scale 1), so that the
            # tolerance means the same force whatever axial_stiffness_scale is
            "k_ref": np.repeat([ea[t] / path[t] for t in range(n)], 3) / self.axial_stiffness_scale,
            "compliance_ratio": 1.0 / self.axial_stiffness_scale,
            "ei_sum": ei_sum,
            "gj_sum": gj_sum,
            "ea": ea,
            "weight": [gamma[k] * lengths[k] for k in range(n)],
            "g": g,
            "arc": replace(
                self.robot,
                segments=tuple(replace(s, bend_limit_rad=math.radians(179.0)) for s in segs),
                corrected=False,
            ),
        }
        object.__setattr__(self, "_c", c)

    # ------------------------------------------------------------------ constants
    @property
    def n_segments(self) -> int:
        """Number of segments n."""
        return int(self._c["n"])

    @property
    def bending_stiffness_nm2(self) -> tuple[float, ...]:
        """Composite E I of every segment (primary + every secondary passing through)."""
        return tuple(self._c["ei_sum"])

    @property
    def torsional_stiffness_nm2(self) -> tuple[float, ...]:
        """G J of every segment: the composite's, or from the disk design with ``hole_fit``."""
        return tuple(self._c["gj_sum"])

    @property
    def axial_stiffness_n_m(self) -> Array:
        """E A / l0 (3n,) of every secondary backbone as an axial spring."""
        return np.array(self._c["k_axial"])

    # ------------------------------------------------------------------ integration
    def _integrate(self, y: Array, tau: Array, record: bool = False) -> _Trajectory:
        """RK4 from the base for unknowns y = [N0, M0 / l] (6, B) and tau (3n, B).

        Works on Python floats (B = 1, fast) when y and tau are 1-D, on (B,) arrays otherwise.
        """
        c = self._c
        n = c["n"]
        steps = self.steps_per_segment
        a, b = c["a"], c["b"]
        scalar = y.ndim == 1
        if scalar:
            yl = [float(v) for v in y]
            tl = [float(v) for v in tau]
            zero, one = 0.0, 1.0
        else:
            yl = list(y)
            tl = list(tau)
            zero = np.zeros(y.shape[1])
            one = np.ones(y.shape[1])
        ls = c["total"]
        sums = []
        per_angle = []
        for k in range(n):
            sa = sb = st = 0.0
            ti = [0.0, 0.0, 0.0]
            for t in range(k, n):  # the backbones passing through segment k
                for i in range(3):
                    f = tl[3 * t + i]
                    sa = sa + f * a[i]
                    sb = sb + f * b[i]
                    st = st + f
                    ti[i] = ti[i] + f
            sums.append((sa, sb, st))
            per_angle.append(ti)
        helix = c["helix"]
        rhs = _rhs_helix if helix else _rhs
        n1, n2, n3 = yl[0], yl[1], yl[2]
        # y[3:6] is the backbones' bending moment K u(0) / l at the base; the cross-section's
        # total moment is that minus the secondaries' share (sum tau x_y, -sum tau x_x, 0)
        m1, m2, m3 = yl[3] * ls - sums[0][1], yl[4] * ls + sums[0][0], yl[5] * ls
        p1 = p2 = p3 = zero
        r11, r12, r13, r21, r22, r23, r31, r32, r33 = (
            one, zero, zero, zero, one, zero, zero, zero, one
        )  # fmt: skip
        lam_all: list[list[Any]] = []
        disk_r: list[list[Any]] = []
        disk_p: list[list[Any]] = []
        shape: list[list[Any]] | None = [[p1, p2, p3]] if record else None
        for k in range(n):
            sa, sb, st = sums[k]
            iei, igj, iea = c["iEI"][k], c["iGJ"][k], c["iEA"][k]
            g1, g2, g3 = c["gg"][k]
            h = c["L"][k] / steps
            a0, a1, a2 = a
            b0, b1, b2 = b

            if helix:
                t0, t1, t2 = per_angle[k]
                kc = (t0, t1, t2, *c["split"][k], iea, a0, a1, a2, b0, b1, b2, c["r2"])
            else:
                kc = (sa, sb, st, iei, igj, iea, a0, a1, a2, b0, b1, b2)

            x = [p1, p2, p3, r11, r12, r13, r21, r22, r23, r31, r32, r33, m1, m2, m3]
            x += [zero, zero, zero]
            h2, h6 = 0.5 * h, h / 6.0
            for j in range(steps):
                s0 = j * h
                # N(s) = N(start) - gamma g s (exact); at the stage points
                na = (n1 - g1 * s0, n2 - g2 * s0, n3 - g3 * s0)
                nb = (na[0] - g1 * h2, na[1] - g2 * h2, na[2] - g3 * h2)
                nc = (na[0] - g1 * h, na[1] - g2 * h, na[2] - g3 * h)
                k1 = rhs(kc, *x[3:15], *na)
                xt = [xi + h2 * ki for xi, ki in zip(x, k1, strict=True)]
                k2 = rhs(kc, *xt[3:15], *nb)
                xt = [xi + h2 * ki for xi, ki in zip(x, k2, strict=True)]
                k3 = rhs(kc, *xt[3:15], *nb)
                xt = [xi + h * ki for xi, ki in zip(x, k3, strict=True)]
                k4 = rhs(kc, *xt[3:15], *nc)
                x = [
                    xi + h6 * (q1 + 2.0 * (q2 + q3) + q4)
                    for xi, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4, strict=True)
                ]
                if shape is not None:
                    shape.append(x[0:3])
            p1, p2, p3 = x[0:3]
            r11, r12, r13, r21, r22, r23, r31, r32, r33 = x[3:12]
            m1, m2, m3 = x[12:15]
            length = c["L"][k]
            n1, n2, n3 = n1 - g1 * length, n2 - g2 * length, n3 - g3 * length
            lam_all.append(x[15:18])
            disk_r.append(x[3:12])
            disk_p.append(x[0:3])
        return _Trajectory(
            [p1, p2, p3],
            [r11, r12, r13, r21, r22, r23, r31, r32, r33],
            [n1, n2, n3],
            [m1, m2, m3],
            lam_all,
            disk_r,
            disk_p,
            shape,
        )

    def _lengths(self, tr: _Trajectory) -> list[Any]:
        """Secondary path lengths (3n) from the per-segment increments."""
        n = self._c["n"]
        out: list[Any] = []
        acc = [0.0, 0.0, 0.0]
        for k in range(n):
            acc = [acc[i] + tr.lam[k][i] for i in range(3)]
            out.extend(acc)
        return out

    # ------------------------------------------------------------------ residuals
    def _tip_wrench(self, wrench: WrenchLike, tr: _Trajectory, col: int | None) -> Array:
        if wrench is None:
            return np.zeros(6)
        if callable(wrench):
            if not all(np.all(np.isfinite(v if col is None else v[col])) for v in tr.tip_r):
                return np.full(6, np.nan)  # a diverged trial step: rejected by the caller
            rot = np.array([v if col is None else v[col] for v in tr.tip_r], dtype=float).reshape(
                3, 3
            )
            pos = np.array([v if col is None else v[col] for v in tr.tip_p], dtype=float)
            w = np.asarray(wrench(rot, pos), dtype=float)
            if w.shape != (6,) or not np.all(np.isfinite(w)):
                raise NonFiniteError(
                    f"the tip-wrench function returned {w!r}; expected 6 finite numbers"
                )
            return w
        return np.asarray(wrench, dtype=float)

    def _residual_batch(
        self, y: Array, q: Array | None, tau_fixed: Array | None, wrench: WrenchLike
    ) -> Array:
        """Scaled residuals (m, B) for unknowns y (m, B); see :meth:`solve`."""
        c = self._c
        ls = c["total"]
        if q is None:
            tau = np.broadcast_to(tau_fixed[:, None], (tau_fixed.shape[0], y.shape[1]))  # type: ignore[index]
        else:
            tau = y[6:]
        tr = self._integrate(y[:6], tau)
        nb = y.shape[1]
        res = np.empty_like(y)
        if callable(wrench):
            w = np.stack([self._tip_wrench(wrench, tr, j) for j in range(nb)], axis=1)
        else:
            w = self._tip_wrench(wrench, tr, None)[:, None]
        for i in range(3):
            res[i] = tr.tip_n[i] - w[i]
            res[3 + i] = (tr.tip_m[i] - w[3 + i]) / ls
        if q is not None:
            lengths = np.array(self._lengths(tr))
            res[6:] = (lengths - c["l0"][:, None] - q[:, None]) * c["k_ref"][:, None] + tau * c[
                "compliance_ratio"
            ]
        return res

    def _residual_one(
        self, y: Array, q: Array | None, tau_fixed: Array | None, wrench: WrenchLike
    ) -> tuple[Array, _Trajectory]:
        c = self._c
        ls = c["total"]
        tau = tau_fixed if q is None else y[6:]
        _pause()
        tr = self._integrate(y[:6], tau)  # type: ignore[arg-type]
        w = self._tip_wrench(wrench, tr, None)
        res = np.empty_like(y)
        for i in range(3):
            res[i] = tr.tip_n[i] - w[i]
            res[3 + i] = (tr.tip_m[i] - w[3 + i]) / ls
        if q is not None:
            lengths = np.array(self._lengths(tr))
            res[6:] = (lengths - c["l0"] - q) * c["k_ref"] + y[6:] * c["compliance_ratio"]
        return res, tr

    def _jacobian(
        self, y: Array, r0: Array, q: Array | None, tau_fixed: Array | None, wrench: WrenchLike
    ) -> Array:
        """Forward-difference Jacobian, every column in one vectorised integration."""
        m = y.shape[0]
        step = 1e-6 * np.maximum(1.0, np.abs(y))
        ys = np.repeat(y[:, None], m, axis=1)
        ys[np.arange(m), np.arange(m)] += step
        _pause()
        rs = self._residual_batch(ys, q, tau_fixed, wrench)
        return (rs - r0[:, None]) / step[None, :]

    # ------------------------------------------------------------------ solving
    def _check_vector(self, v: Any, name: str, size: int) -> Array:
        arr = np.asarray(v, dtype=float)
        if arr.shape != (size,):
            raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise NonFiniteError(f"{name} must be finite, got {arr!r}")
        return arr

    def _check_wrench(self, wrench: WrenchLike) -> WrenchLike:
        if wrench is None or callable(wrench):
            return wrench
        return self._check_vector(wrench, "wrench", 6)

    def initial_guess(self, q: Array | None, wrench: WrenchLike, tau: Array | None = None) -> Array:
        """Unknowns for a cold start, from the circular-arc configuration psi(q).

        Unloaded and in the inextensible limit this is the exact solution: each segment is an
        arc of curvature u = (phi/L) (sin delta, cos delta, 0) in its base frame, so
        E I_k u = (sum tau x_y, -sum tau x_x) over the backbones in segment k; the common
        mode of q adds E A / l0 preload. The tip wrench adds the arc model's response
        (eq. 13) and the base wrench the tip wrench and the weight of every segment.
        """
        c = self._c
        n = c["n"]
        arc: RobotModel = c["arc"]
        psi = np.array([math.pi / 2, 0.0] * n)
        if q is not None:
            with contextlib.suppress(InputError):
                psi = arc.configuration(q)
        rot, pos = arc.tip_pose(psi)
        w = np.zeros(6)
        if wrench is not None:
            w = np.asarray(wrench(rot, pos) if callable(wrench) else wrench, float)
        g = np.array(c["g"])
        force = w[:3].copy()
        moment = w[3:] + np.cross(pos, w[:3])
        curve = arc.backbone_curve(psi, points_per_segment=2)
        for k in range(n):
            wk = c["weight"][k] * g
            force += wk
            moment += np.cross(curve[2 * k + 1], wk)
        y = np.empty(6 + (3 * n if q is not None else 0))
        y[:3] = force
        if q is not None:
            r = self.robot.pitch_radius_m
            a, b = np.array(c["a"]), np.array(c["b"])
            phi = math.pi / 2 - psi[0::2]
            kappa = phi / np.array(c["L"])
            sb = np.array(c["ei_sum"]) * kappa * np.sin(psi[1::2])
            sa = -np.array(c["ei_sum"]) * kappa * np.cos(psi[1::2])
            own_a = sa - np.append(sa[1:], 0.0)
            own_b = sb - np.append(sb[1:], 0.0)
            tau = (2.0 / (3.0 * r * r)) * (own_a[:, None] * a + own_b[:, None] * b)
            loaded = arc.backbone_forces(psi, w) - arc.backbone_forces(psi, np.zeros(6))
            common = (q - arc.joint_values(psi)) * c["k_axial"]
            y[6:] = tau.reshape(-1) + loaded + common
            y[3:6] = self._bending_unknowns(moment, y[6:])
        else:
            y[3:6] = self._bending_unknowns(moment, np.zeros(3 * n) if tau is None else tau)
        return y

    def _bending_unknowns(self, moment: Array, tau: Array) -> Array:
        """y[3:6] = (M(0) + (sum tau x_y, -sum tau x_x, 0)) / l from the base moment M(0)."""
        a, b = np.array(self._c["a"]), np.array(self._c["b"])
        t = np.asarray(tau, float).reshape(-1, 3).sum(axis=0)
        return (moment + np.array([t @ b, -(t @ a), 0.0])) / self._c["total"]

    def _base_moment(self, y: Array, tau: Array) -> Array:
        """M(0) from the unknowns (inverse of :meth:`_bending_unknowns`)."""
        a, b = np.array(self._c["a"]), np.array(self._c["b"])
        t = np.asarray(tau, float).reshape(-1, 3).sum(axis=0)
        return y[3:6] * self._c["total"] - np.array([t @ b, -(t @ a), 0.0])

    def solve(
        self,
        q: Any,
        wrench: WrenchLike = None,
        guess: Equilibrium | None = None,
    ) -> Equilibrium:
        """Displacement control: the equilibrium for actuator positions q (3n,) in m.

        ``wrench`` is the external tip wrench (6,) in {b1} about the end-disk centre, or a
        function (R_tip, p_tip) -> wrench for pose-dependent loads (a weight on a probe, a
        spring contact). ``guess`` warm-starts from a previous equilibrium (and its
        Jacobian). Raises :class:`ConvergenceError` if Newton does not converge.
        """
        qa = self._check_vector(q, "q", 3 * self.n_segments)
        return self._solve(qa, None, self._check_wrench(wrench), guess)

    def solve_forces(
        self,
        tau: Any,
        wrench: WrenchLike = None,
        guess: Equilibrium | None = None,
    ) -> Equilibrium:
        """Force control: the equilibrium shape for given backbone forces tau (3n,) in N."""
        ta = self._check_vector(tau, "tau", 3 * self.n_segments)
        return self._solve(None, ta, self._check_wrench(wrench), guess)

    def _solve(
        self, q: Array | None, tau: Array | None, wrench: WrenchLike, guess: Equilibrium | None
    ) -> Equilibrium:
        m = 6 + (3 * self.n_segments if q is not None else 0)
        if guess is not None and guess._unknowns.shape == (m,):
            y = guess._unknowns.copy()
            jac = guess._jacobian
        else:
            if callable(wrench):
                # cold start with a pose-dependent load: first with the load frozen at the
                # arc model's tip pose, then the real problem from there
                arc: RobotModel = self._c["arc"]
                psi0 = arc.configuration(q) if q is not None else None
                frozen = np.asarray(
                    wrench(*arc.tip_pose(psi0))
                    if psi0 is not None
                    else wrench(np.eye(3), np.array([0, 0, self._c["total"]])),
                    float,
                )
                first = self._solve(q, tau, frozen, None)
                final = self._solve(q, tau, wrench, first)
                return replace(
                    final,
                    iterations=final.iterations + first.iterations,
                    jacobians=final.jacobians + first.jacobians,
                )
            y = self.initial_guess(q, wrench, tau)
            jac = None
        r, _ = self._residual_one(y, q, tau, wrench)
        norm = float(np.max(np.abs(r)))
        jacobians = 0
        it = 0
        updates = 0  # Broyden updates in this solve since the last finite-difference Jacobian
        while norm > self.tolerance_n:
            if it >= self.max_iterations or not math.isfinite(norm):
                where = (
                    "" if q is None else f" at actuator positions q = {np.round(q, 6).tolist()} m"
                )
                raise ConvergenceError(
                    f"Cosserat shooting did not converge in {it} iterations: largest residual "
                    f"{norm:.3g} N (tolerance {self.tolerance_n:g} N){where}"
                )
            fresh = jac is None
            if jac is None:
                jac = self._jacobian(y, r, q, tau, wrench)
                jacobians += 1
                updates = 0
            try:
                lu = scipy.linalg.lu_factor(jac, check_finite=True)
            except (ValueError, np.linalg.LinAlgError):
                lu = None
            if lu is None or not np.all(np.isfinite(lu[0])) or np.any(np.diag(lu[0]) == 0.0):
                if fresh:
                    raise ConvergenceError(
                        "Cosserat shooting: singular Jacobian (no unique equilibrium)"
                    )
                jac = None
                continue
            dy = -scipy.linalg.lu_solve(lu, r)
            ndy = float(np.linalg.norm(dy))
            it += 1
            # damped Newton with the affine-invariant (natural) monotonicity test of
            # Deuflhard: the residuals mix stiff length and soft moment equations, so the
            # simplified Newton correction, not the residual, measures progress
            lam = 1.0
            ok = False
            while True:
                y_new = y + lam * dy
                r_new, _ = self._residual_one(y_new, q, tau, wrench)
                norm_new = float(np.max(np.abs(r_new)))
                if math.isfinite(norm_new):
                    if norm_new <= self.tolerance_n:
                        ok = True
                        break
                    bar = float(np.linalg.norm(scipy.linalg.lu_solve(lu, r_new)))
                    if bar <= (1.0 - 0.25 * lam) * ndy:
                        ok = True
                        break
                if not fresh or lam < 1e-3:
                    break
                lam *= 0.5
            if not ok:
                if fresh:
                    raise ConvergenceError(
                        f"Cosserat shooting stalled after {it} iterations: largest residual "
                        f"{norm:.3g} N (tolerance {self.tolerance_n:g} N)"
                    )
                jac = None  # a stale Jacobian: refresh it
                continue
            # Broyden's (good) rank-one update keeps the Jacobian for the next step
            step = y_new - y
            jac = jac + np.outer(r_new - r - jac @ step, step) / float(step @ step)
            updates += 1
            if lam < 1.0 and not fresh:
                jac = None
            y, r, norm = y_new, r_new, norm_new
        if updates >= _STALE_AFTER or jac is None:
            # many rank-one updates: a fresh Jacobian at the solution makes the next warm
            # start (a nearby equilibrium) converge in a few cheap iterations
            jac = self._jacobian(y, r, q, tau, wrench)
            jacobians += 1
        return self._equilibrium(y, q, tau, wrench, it, jacobians, norm, jac)

    def _equilibrium(
        self,
        y: Array,
        q: Array | None,
        tau: Array | None,
        wrench: WrenchLike,
        it: int,
        jacobians: int,
        norm: float,
        jac: Array | None,
    ) -> Equilibrium:
        c = self._c
        t = y[6:].copy() if q is not None else np.asarray(tau, float).copy()
        tr = self._integrate(y[:6], t, record=True)
        w = self._tip_wrench(wrench, tr, None)
        n = c["n"]
        assert tr.shape is not None
        return Equilibrium(
            q=None if q is None else q.copy(),
            tau=t,
            base_wrench=np.concatenate([y[:3], self._base_moment(y, t)]),
            wrench=w,
            tip_rot=np.array(tr.tip_r, float).reshape(3, 3),
            tip_pos=np.array(tr.tip_p, float),
            disk_rot=np.array(tr.disk_r, float).reshape(n, 3, 3),
            disk_pos=np.array(tr.disk_p, float),
            shape=np.array(tr.shape, float),
            lengths=np.array(self._lengths(tr), float),
            iterations=it,
            jacobians=jacobians,
            residual=norm,
            _unknowns=y.copy(),
            _jacobian=jac,
        )

    def tip_wrench_from(self, tau: Any, base_wrench: Any) -> Array:
        """Integrate from a base wrench [N0; M0] with backbone forces tau: the tip [N; M].

        The statics consistency check: for a solved equilibrium this is the applied tip
        wrench to solver tolerance.
        """
        ta = self._check_vector(tau, "tau", 3 * self.n_segments)
        bw = self._check_vector(base_wrench, "base_wrench", 6)
        y = np.concatenate([bw[:3], self._bending_unknowns(bw[3:], ta)])
        tr = self._integrate(y, ta)
        return np.array([*tr.tip_n, *tr.tip_m], float)


#: continuation: halve the step from the last equilibrium at most this many times
MAX_BISECTIONS = 10


def solve_by_continuation(
    model: CosseratRobot,
    q: Any,
    wrench: WrenchLike,
    start: Equilibrium | None = None,
) -> Equilibrium:
    """:meth:`CosseratRobot.solve`, falling back to continuation from ``start``.

    Newton from ``start`` (or cold); if that fails, the straight path from
    (start.q, start.wrench) to (q, wrench) is followed in steps, each warm-started from the
    last, the step halved on failure up to :data:`MAX_BISECTIONS` times (then
    :class:`ConvergenceError`). Without ``start`` the path begins at the unloaded robot.
    """
    qa = np.asarray(q, dtype=float)
    try:
        return model.solve(qa, wrench, guess=start)
    except ConvergenceError:
        if start is None or start.q is None:
            start = model.solve(np.zeros_like(qa) if start is None else qa, None)
    q_from = start.q if start.q is not None else np.zeros_like(qa)
    w_from = start.wrench.copy()
    target = wrench

    def full(rot: Array, pos: Array) -> Array:
        if target is None:
            return np.zeros(6)
        if callable(target):
            return np.asarray(target(rot, pos), float)
        return np.asarray(target, float)

    lam, step, eq, halvings = 0.0, 0.5, start, 0
    while lam < 1.0:
        nxt = min(1.0, lam + step)

        def blended(rot: Array, pos: Array, a: float = nxt) -> Array:
            return (1.0 - a) * w_from + a * full(rot, pos)

        try:
            eq = model.solve(q_from + nxt * (qa - q_from), blended, guess=eq)
        except ConvergenceError:
            halvings += 1
            if halvings > MAX_BISECTIONS:
                raise
            step *= 0.5
            continue
        lam = nxt
    return model.solve(qa, wrench, guess=eq)
