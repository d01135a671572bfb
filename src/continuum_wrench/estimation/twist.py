"""A twist-aware wrench estimator: the wrench together with the deflected shape (issue 15).

The paper's estimator (eqs. 13-17) takes the shape from the actuator positions alone
(constant-curvature bends, no twist) and its Jacobians at that unloaded shape. Here each
segment t is a constant-strain Cosserat segment: curvature u_t = (u_x, u_y, u_z) in its base
frame, u_z the uniform twist rate, so its end disk is the SE(3) exponential of L_t u_t (a
bend plus a twist; with u_z = 0 exactly the paper's arc, eq. 4). A secondary backbone at
r_i = r (cos a_i, sin a_i, 0), a_i = (i - 1) 2 pi / 3, then has the path length (a helix)

    l_ti = L_t sqrt((1 + u_x r_iy - u_y r_ix)^2 + (r u_z)^2)

and the actuators hold q_ti = sum_{k <= t} (l_ki - L_k) + c_t tau_ti (c_t the backbone's
axial compliance, tau positive in compression). The energy, eq. (14) with torsion, is
E = sum_t L_t / 2 (EI_t (u_x^2 + u_y^2) + GJ_t u_z^2), and the statics are eq. (13) around
the deflected state, 3n equations:

    dE/du - J_q(u)^T tau - J_x(u)^T W = 0

with J_q = dq/du (its twist column is the tension torque of the helix) and J_x the tip
twist per curvature at the deflected shape. With the 2n differential actuator equations
(the common mode of each segment carries the unknown preload, as in the paper) these are
3n + 2n = 15 equations for the 3n + 6 = 15 unknowns (u, W) when n = 3. They are solved by
a fixed number of Newton iterations (:class:`TwistModel`), so an estimate is a deterministic
function of (q, tau): live and replay agree bit for bit, and a batch gives the same numbers
as single calls. The iterations start from the paper's shape (the bends of q - c tau, no
twist) and the paper's estimate; where they do not reach a converged, stable state from
there, once more from the same shape and no load, W = 0, the unloaded robot. Where the
paper's model is far off (hundreds of grams at some poses of the grids of
docs/estimation.md), Newton from its estimate leaves for another equilibrium or none, while
a lab's loads are tens of grams from W = 0. Where neither start converges, the estimate is
the paper's (the fallback).

Derivatives: J_x, J_q and dE/du analytic (the segment exponential's left Jacobian); the
Newton matrix's load-dependent part (d(J_x^T W)/du, the geometric stiffness of the load, as
large as GJ at the paper's loads) by a forward difference of those. Stiffness parameters
(:class:`TwistStiffness`, per segment EI, GJ_eff and the axial compliance) are calibration
data (:mod:`estimation.calibration`).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.constants import TWIST_MAX_PIECES
from continuum_wrench.errors import (
    ContinuumWrenchError,
    DependencyMissingError,
    InputError,
    OutOfRangeError,
    ShapeError,
)
from continuum_wrench.estimation import kinematics as _kin
from continuum_wrench.estimation import segment_kernel as _seg

Array = NDArray[np.float64]

__all__ = [
    "CONVERGED",
    "DEFAULT_ITERATIONS",
    "DEFAULT_PIECES",
    "MAX_PIECES",
    "MAX_STEP_RAD",
    "TwistModel",
    "TwistResult",
    "TwistStiffness",
    "compiled_available",
    "nominal_stiffness",
]

#: Newton iterations per estimate (fixed: deterministic; see the module doc); per start
DEFAULT_ITERATIONS = 8
#: constant-strain elements per segment (a stiffness without its own count)
DEFAULT_PIECES = 1
#: the most elements per segment
MAX_PIECES = TWIST_MAX_PIECES
#: an estimate has converged when its last residual is below this (rad and 1/m)
CONVERGED = 1e-4
#: the largest change of a segment's bend or twist angle in one iteration (rad)
MAX_STEP_RAD = 0.5
_BETA = 2.0 * math.pi / 3.0
_CA = np.cos(_BETA * np.arange(3))
_SA = np.sin(_BETA * np.arange(3))
_H_REAL = 1e-5  # forward difference of the Newton matrix (1/m)
_CHUNK = 256  # samples per pass of the fast path's batch (its arrays stay in cache)
#: orthonormal differential combinations of a segment's three backbones
_DIFF = np.array([[2.0, -1.0, -1.0], [0.0, 1.0, -1.0]]) / np.array(
    [[math.sqrt(6.0)], [math.sqrt(2.0)]]
)


@dataclass(frozen=True)
class TwistStiffness:
    """Per-segment stiffness of the reduced model (SI).

    ei_nm2: bending stiffness of the segment's composite (the primary and every secondary
    through it); gj_nm2: its effective torsional stiffness; compliance_m_n: the axial
    compliance of one of the segment's own secondary backbones (base to its end disk);
    pieces: the constant-strain elements per segment the values are for (a fit is one of its
    discretisation: the estimator built from it takes the same).
    """

    ei_nm2: tuple[float, ...]
    gj_nm2: tuple[float, ...]
    compliance_m_n: tuple[float, ...]
    pieces: int = 1

    def __post_init__(self) -> None:
        pc = self.pieces
        if isinstance(pc, bool) or not (isinstance(pc, int) and 1 <= pc <= MAX_PIECES):
            raise InputError(
                f"twist stiffness: pieces must be an integer in 1..{MAX_PIECES}, "
                f"got {self.pieces!r}"
            )
        n = len(self.ei_nm2)
        if len(self.gj_nm2) != n or len(self.compliance_m_n) != n:
            raise ShapeError("twist stiffness: ei_nm2, gj_nm2 and compliance_m_n differ in length")
        for name in ("ei_nm2", "gj_nm2"):
            vals = getattr(self, name)
            if not all(math.isfinite(v) and v > 0 for v in vals):
                raise InputError(f"twist stiffness: {name} must be positive, got {list(vals)}")
        if not all(math.isfinite(v) and v >= 0 for v in self.compliance_m_n):
            raise InputError(
                f"twist stiffness: compliance_m_n must be >= 0, got {list(self.compliance_m_n)}"
            )

    @classmethod
    def of_table(cls, table: Any, pieces: int | None = None) -> TwistStiffness:
        """From a calibration's ``[twist]`` table (``actuation.units.TwistStiffnessTable``:
        ``ei_nm2``, ``gj_nm2``, ``compliance_m_n``, ``pieces``), checked here; ``pieces``
        overrides the table's (a refit for another discretisation)."""
        return cls(
            tuple(table.ei_nm2),
            tuple(table.gj_nm2),
            tuple(table.compliance_m_n),
            table.pieces if pieces is None else pieces,
        )

    def scaled(self, ei: Any = 1.0, gj: Any = 1.0, compliance: Any = 1.0) -> TwistStiffness:
        """A copy with every group multiplied per segment (scalars or (n,))."""
        n = len(self.ei_nm2)

        def mul(vals: tuple[float, ...], f: Any) -> tuple[float, ...]:
            return tuple((np.asarray(vals) * np.broadcast_to(np.asarray(f, float), (n,))).tolist())

        return TwistStiffness(
            mul(self.ei_nm2, ei),
            mul(self.gj_nm2, gj),
            mul(self.compliance_m_n, compliance),
            self.pieces,
        )


def nominal_stiffness(
    model: Any, poisson_ratio: float = 0.33, pieces: int = DEFAULT_PIECES
) -> TwistStiffness:
    """The design values of ``model`` (a RobotModel): composite EI_t = EI_t + 3 sum_{k>=t}
    EI_k, GJ_t = EI_t / (1 + nu) of the same composite (the tubes' own G J: the soft end
    of docs/cosserat.md), compliance = (L_1 + .. + L_t) / (E A_t); for ``pieces`` elements
    per segment (the values do not depend on it)."""
    segs = model.segments
    ei = [s.bending_stiffness_nm2 for s in segs]
    comp = [ei[k] + 3.0 * sum(ei[k:]) for k in range(len(segs))]
    path = np.cumsum([s.length_m for s in segs])
    area = [math.pi / 4 * (s.outer_diameter_m**2 - s.inner_diameter_m**2) for s in segs]
    return TwistStiffness(
        tuple(comp),
        tuple(v / (1.0 + poisson_ratio) for v in comp),
        tuple(
            float(p / (s.youngs_modulus_pa * a)) for p, s, a in zip(path, segs, area, strict=True)
        ),
        pieces,
    )


@dataclass(frozen=True)
class TwistResult:
    """A twist estimate (leading batch shape of the inputs).

    wrench (..., 6) on the robot in {b1} about the end-disk centre of segment n, as the
    paper estimator's: the twist model's where it converged (:data:`CONVERGED`) to a stable
    state, else the paper's (``twist_wrench`` keeps the model's own); curvature (..., n, 3)
    the deflected shape's u_t (1/m, u_z the twist rate: the twist angle is L_t u_z);
    sensitivity (..., 6, 3n) dW/dtau at the deflected shape (eq. 22); model_sensitivity
    (..., 6, 3n) dW/d(log stiffness) per parameter (EI_1..n, GJ_1..n, compliance_1..n);
    residual (...) the largest |equation| before the last step, in rad (kinematics,
    divided by r) and 1/m (statics, divided by EI_t L_t), an upper estimate of the final
    error (Newton converges quadratically); paper_wrench the paper's estimate (the
    fallback); valid the paper's, and False where the twist model did not converge or is
    unstable.
    """

    wrench: Array
    curvature: Array
    sensitivity: Array
    model_sensitivity: Array
    residual: Array
    paper_wrench: Array
    valid: Array
    condition: Array
    #: (...) the equilibrium found is stable: the statics' stiffness restricted to the
    #: shapes the actuators allow (the null space of the kinematic rows) is positive
    #: definite (its symmetric part). An unstable one is not the robot's state: the
    #: stiffness is wrong there (e.g. a G J so low that the backbones' compression
    #: buckles the twist)
    stable: Array = field(default_factory=lambda: np.ones((), dtype=bool))
    #: (..., 6) the twist model's wrench whatever its convergence and stability
    #: (``wrench`` falls back to the paper's where the model has no converged, stable state)
    twist_wrench: Array = field(default_factory=lambda: np.zeros(6))

    def twist_rad(self, model: Any) -> Array:
        """Twist angle (..., n) of every segment, L_t u_z (rad)."""
        lengths = np.array([s.length_m for s in model.segments])
        return self.curvature[..., 2] * lengths  # the mean twist rate times L

    def error_bound(
        self, tau_error_n: float | Array, stiffness_std: Array | None = None
    ) -> tuple[Array, Array]:
        """(force bound N, moment bound N m): eq. (22) with the sensitivity at the deflected
        shape, plus the model term sqrt(sum_j (dW/dp_j sigma_j)^2) over the stiffness
        parameters' relative std (log) ``stiffness_std`` (3n,) (None: no model term)."""
        e = np.asarray(tau_error_n, float)
        shape = (*self.sensitivity.shape[:-2], self.sensitivity.shape[-1])
        norm_e = np.sqrt(np.sum(np.broadcast_to(e, shape) ** 2, axis=-1))
        fb = np.sqrt(np.sum(self.sensitivity[..., :3, :] ** 2, axis=(-1, -2))) * norm_e
        mb = np.sqrt(np.sum(self.sensitivity[..., 3:, :] ** 2, axis=(-1, -2))) * norm_e
        if stiffness_std is not None:
            d = self.model_sensitivity * np.asarray(stiffness_std, float)
            fb = fb + np.sqrt(np.sum(d[..., :3, :] ** 2, axis=(-1, -2)))
            mb = mb + np.sqrt(np.sum(d[..., 3:, :] ** 2, axis=(-1, -2)))
        return fb, mb


def _mm3(a: Array, b: Array) -> Array:
    """Batched 3 x 3 products (B, 3, 3): matmul for a few (one BLAS call per matrix), entry
    by entry for many (numpy's matmul on 1e4 tiny matrices is 10x slower)."""
    if a.shape[0] <= 64:
        return a @ b
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    for i in range(3):
        for j in range(3):
            out[:, i, j] = (
                a[:, i, 0] * b[:, 0, j] + a[:, i, 1] * b[:, 1, j] + a[:, i, 2] * b[:, 2, j]
            )
    return out


@dataclass(frozen=True)
class TwistModel:
    """The twist-aware estimator for a 3-segment ``model`` (a RobotModel).

    ``model`` gives the geometry, the paper estimate the iterations start from and the
    kinematic corrections (applied to the actuator positions as in the paper's inverse);
    ``stiffness`` the reduced model's EI, GJ_eff and axial compliance (default
    :func:`nominal_stiffness`); ``iterations`` the fixed Newton count.
    """

    model: Any
    stiffness: TwistStiffness | None = None
    iterations: int = DEFAULT_ITERATIONS
    #: constant-strain elements per segment (1: one bend and one uniform twist each; more
    #: let curvature and twist vary along a segment, as a tip load's moment does); None:
    #: the stiffness's own (``TwistStiffness.pieces``); a count other than the stiffness's
    #: is refused (a fit holds for its own discretisation)
    pieces: int | None = None
    #: ``"compiled"`` (numba: one element per segment the fast path's Newton,
    #: ``_twist_jit.solve_batch``; more the reference Newton one sample at a time,
    #: ``_twist_jit.solve_batch_pieces``, from the fast path's starts; without numba it falls
    #: back to ``"fast"``, or ``"reference"`` for more elements, with a warning), ``"fast"``
    #: (one element in numpy: the structure-of-arrays Newton of :func:`_fast_solve`; more
    #: elements run the reference) or ``"reference"`` (the general element-array Newton, any
    #: ``pieces``; the test oracle of the others). Each gives batch and single estimates
    #: bit for bit the same; ``kernel`` says which one runs
    method: str = "compiled"
    _k: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.model
        if m.n_segments != 3:
            raise InputError(
                f"the twist estimator needs 3 segments (15 equations, 15 unknowns); "
                f"{m.name} has {m.n_segments}"
            )
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 50):
            raise InputError(f"iterations must be an integer in 1..50, got {self.iterations!r}")
        pc = self.pieces
        if pc is not None and (
            isinstance(pc, bool) or not (isinstance(pc, int) and 1 <= pc <= MAX_PIECES)
        ):
            raise InputError(f"pieces must be an integer in 1..{MAX_PIECES}, got {pc!r}")
        if self.method not in _METHODS:
            raise InputError(f"method must be one of {_METHODS}, got {self.method!r}")
        st = self.stiffness
        if st is None:
            st = nominal_stiffness(m, pieces=DEFAULT_PIECES if pc is None else pc)
        elif pc is not None and pc != st.pieces:
            raise InputError(
                f"pieces {pc} differs from the stiffness's {st.pieces} (the stiffness was "
                "fitted for its own count of elements per segment)"
            )
        object.__setattr__(self, "pieces", st.pieces)
        if len(st.ei_nm2) != m.n_segments:
            raise ShapeError(
                f"twist stiffness has {len(st.ei_nm2)} segments, the robot {m.n_segments}"
            )
        object.__setattr__(self, "stiffness", st)
        lengths = np.array([s.length_m for s in m.segments])
        uncorrected = replace(
            m,
            corrected=False,
            segments=tuple(replace(s, bend_limit_rad=math.pi) for s in m.segments),
        )
        loose = replace(m, segments=tuple(replace(s, bend_limit_rad=math.pi) for s in m.segments))
        pc = self.pieces
        k = {
            "Lseg": lengths,
            "L": np.repeat(lengths / pc, pc),  # per element
            "p": pc,
            "r": float(m.pitch_radius_m),
            "ei": np.repeat(np.array(st.ei_nm2), pc),
            "gj": np.repeat(np.array(st.gj_nm2), pc),
            "comp": np.repeat(np.array(st.compliance_m_n), 3),
            "loose": loose,
            "plain": uncorrected,
            "corrected": bool(m.corrected),
            "cache": {},  # the paper's terms at the last q of a single estimate
            "kernel": _kernel(self.method, pc),
        }
        ls = lengths[:, None, None]
        stiff = np.array([st.ei_nm2, st.ei_nm2, st.gj_nm2])  # (component, segment)
        k.update(
            Ls=ls,
            Ls2=ls * ls,
            rSA=(k["r"] * _SA)[:, None, None, None],
            rCA=(k["r"] * _CA)[:, None, None, None],
            nrCA=(-k["r"] * _CA)[:, None, None, None],
            gs=(stiff * lengths)[:, :, None, None],
            eye=np.eye(3)[:, :, None, None],
            rnorm=np.concatenate([np.ones(6), np.repeat(1.0 / (stiff[0] * lengths), 3)]),
        )
        object.__setattr__(self, "_k", k)
        if k["kernel"] == "compiled":
            self.warm_up()

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickled as its arguments: a process that loads it (a replay worker) builds its
        own terms, chooses its own kernel and compiles it ahead."""
        return (TwistModel, (self.model, self.stiffness, self.iterations, self.pieces, self.method))

    @property
    def kernel(self) -> str:
        """The Newton that runs: ``"compiled"`` (numba), ``"fast"`` (numpy) or
        ``"reference"``; a function of ``method``, ``pieces`` and whether numba imports, so
        that replay on the same install gives the same bits as live. ``"compiled"`` gives
        ``"fast"``'s bits where numba's LAPACK and sin/cos are numpy's (the reference
        install: every field the same), else agrees to rounding (~1e-13 on a converged
        wrench); with more than one element per segment it agrees with the reference to
        rounding where both converge to the same equilibrium (~1e-13 on the wrench, ~1e-7
        on the sensitivities), but it starts from the paper's estimate at q, the reference
        at q - c tau: 2-3 % of samples find another equilibrium or none, and the fallback
        ``paper_wrench`` differs by that start (docs/estimation.md)."""
        return str(self._k["kernel"])

    def warm_up(self) -> float:
        """Compile (or load from numba's cache) the compiled kernel, once per process, so
        the first live estimate is not a JIT; the seconds it took (0 once warm or without
        the compiled kernel). The constructor calls it."""
        if self._k["kernel"] != "compiled":
            return 0.0
        return _warm_up(self._k["p"])

    # ------------------------------------------------------------------ pieces
    def _start(self, q: Array, tau: Array) -> tuple[Array, Array, Array, Array, Array]:
        """Paper estimate at q - c tau: (u0 (N, n, 3), W0 (N, 6), qloc (N, n, 3) the local
        uncorrected-equivalent actuator displacements, valid, condition)."""
        k = self._k
        qg = q - k["comp"] * tau
        try:
            psi = k["loose"].configuration(qg)
        except OutOfRangeError:  # a bend past pi: taken at pi, as the fast path does
            psi = self._configuration(qg)[0]
        res = k["loose"].estimate_wrench_batch(psi, tau)
        if k["corrected"]:  # the corrections map q to the bend; the exact model takes it
            qg = k["plain"].joint_values(psi)
        n = len(k["Lseg"])
        coupled = qg.reshape(-1, n, 3)
        qloc = np.diff(coupled, axis=-2, prepend=np.zeros_like(coupled[:, :1, :]))
        phi = np.pi / 2 - psi[:, 0::2]
        delta = psi[:, 1::2]
        curv = phi / k["Lseg"]
        u0 = np.stack([curv * np.sin(delta), curv * np.cos(delta), np.zeros_like(curv)], axis=-1)
        u0 = np.repeat(u0, k["p"], axis=1)  # every element of a segment alike
        return u0, np.asarray(res.wrench), qloc, np.asarray(res.valid), np.asarray(res.condition)

    def _terms(self, u: Array, tsum: Array, wrench: Array) -> tuple[Array, Array, Array, Array]:
        """At curvatures u (B, n, 3): kinematic lengths ell (B, n, 3), their derivatives
        dl (B, n, 3 backbones, 3 vars), J_x (B, 6, 3n) and the statics residual (B, 3n)
        dE/du - J_q^T tau - J_x^T W (tsum (B, n, 3): summed backbone force at each angle).

        Analytic: with w = L u and t = |w|, the segment's rotation is exp(w^), its
        angular velocity per dw the left Jacobian J_l(w) = I + B w^ + C w^2, and its end
        position L J_l(w) e3, differentiated through B(t^2), C(t^2)."""
        k = self._k
        b, n = u.shape[0], u.shape[1]
        lg = k["L"]
        w = u * lg[:, None]
        wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
        t2 = wx * wx + wy * wy + wz * wz
        small = t2 < 1e-4
        ts = np.where(small, 1.0, t2)
        t = np.sqrt(ts)
        st, ct = np.sin(t), np.cos(t)
        a_ = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, st / t)
        b_ = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - ct) / ts)
        c_ = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (t - st) / (ts * t))
        # dB/d(t^2), dC/d(t^2)
        db = np.where(small, -1.0 / 24.0 + t2 / 360.0, (a_ - 2.0 * b_) / (2.0 * ts))
        dc = np.where(small, -1.0 / 120.0 + t2 / 2520.0, (b_ - 3.0 * c_) / (2.0 * ts))
        # rotation R = I + A w^ + B w^2 (B, n, 3, 3)
        rot = np.empty((b, n, 3, 3))
        rot[..., 0, 0] = 1.0 - b_ * (wy * wy + wz * wz)
        rot[..., 1, 1] = 1.0 - b_ * (wx * wx + wz * wz)
        rot[..., 2, 2] = 1.0 - b_ * (wx * wx + wy * wy)
        rot[..., 0, 1] = -a_ * wz + b_ * wx * wy
        rot[..., 1, 0] = a_ * wz + b_ * wx * wy
        rot[..., 0, 2] = a_ * wy + b_ * wx * wz
        rot[..., 2, 0] = -a_ * wy + b_ * wx * wz
        rot[..., 1, 2] = -a_ * wx + b_ * wy * wz
        rot[..., 2, 1] = a_ * wx + b_ * wy * wz
        # J_l = I + B w^ + C w^2: angular velocity (local base frame) per dw
        jl = np.empty((b, n, 3, 3))
        jl[..., 0, 0] = 1.0 - c_ * (wy * wy + wz * wz)
        jl[..., 1, 1] = 1.0 - c_ * (wx * wx + wz * wz)
        jl[..., 2, 2] = 1.0 - c_ * (wx * wx + wy * wy)
        jl[..., 0, 1] = -b_ * wz + c_ * wx * wy
        jl[..., 1, 0] = b_ * wz + c_ * wx * wy
        jl[..., 0, 2] = b_ * wy + c_ * wx * wz
        jl[..., 2, 0] = -b_ * wy + c_ * wx * wz
        jl[..., 1, 2] = -b_ * wx + c_ * wy * wz
        jl[..., 2, 1] = b_ * wx + c_ * wy * wz
        # p = L (e3 + B (wy, -wx, 0) + C (wx wz, wy wz, wz^2 - t^2)); dp/dw (B, n, 3, 3)
        v1 = np.stack([wy, -wx, np.zeros_like(wx)], axis=-1)
        v2 = np.stack([wx * wz, wy * wz, -(wx * wx + wy * wy)], axis=-1)
        pos = lg[:, None] * (b_[..., None] * v1 + c_[..., None] * v2)
        pos[..., 2] += lg
        dpdw = 2.0 * (
            db[..., None, None] * v1[..., :, None] + dc[..., None, None] * v2[..., :, None]
        )
        dpdw = dpdw * w[..., None, :]
        dpdw[..., 0, 1] += b_
        dpdw[..., 1, 0] -= b_
        cz = c_ * wz
        dpdw[..., 0, 0] += cz
        dpdw[..., 0, 2] += c_ * wx
        dpdw[..., 1, 1] += cz
        dpdw[..., 1, 2] += c_ * wy
        dpdw[..., 2, 0] -= 2.0 * c_ * wx
        dpdw[..., 2, 1] -= 2.0 * c_ * wy
        dpdu = dpdw * (lg * lg)[:, None, None]  # dp/du = L dp/dw, p itself carries L
        wloc = jl * lg[:, None, None]  # angular velocity per du
        # backbone path lengths and their derivatives (B, n, 3) / (B, n, 3, 3)
        r = k["r"]
        lin = 1.0 + r * (u[..., 0, None] * _SA - u[..., 1, None] * _CA)
        tw = r * u[..., 2, None]
        cc = np.sqrt(lin * lin + tw * tw)
        ell0 = lg[:, None] * (cc - 1.0)
        dl = np.empty((b, n, 3, 3))
        g = lg[:, None] / cc
        dl[..., 0] = g * lin * r * _SA
        dl[..., 1] = -g * lin * r * _CA
        dl[..., 2] = g * r * tw
        # stack: base frames R_{k-1}, P_{k-1}; tip twist per du in {b1}
        jx = np.empty((b, 6, 3 * n))
        rr = np.broadcast_to(np.eye(3), (b, 3, 3))
        pp = np.zeros((b, 3))
        base_r, end_p = [], []
        for i in range(n):
            base_r.append(rr)
            pp = pp + np.sum(rr * pos[:, i, None, :], axis=-1)
            rr = _mm3(rr, rot[:, i])
            end_p.append(pp)
        for i in range(n):
            om = _mm3(base_r[i], wloc[:, i])  # (B, 3, 3 vars)
            vv = _mm3(base_r[i], dpdu[:, i])
            lever = pp - end_p[i]  # (B, 3)
            lx, ly, lz = lever[:, 0, None], lever[:, 1, None], lever[:, 2, None]
            vv[:, 0] += om[:, 1] * lz - om[:, 2] * ly  # + om x lever, per variable
            vv[:, 1] += om[:, 2] * lx - om[:, 0] * lz
            vv[:, 2] += om[:, 0] * ly - om[:, 1] * lx
            jx[:, :3, 3 * i : 3 * i + 3] = vv
            jx[:, 3:, 3 * i : 3 * i + 3] = om
        grad_e = np.stack(
            [lg * k["ei"] * u[..., 0], lg * k["ei"] * u[..., 1], lg * k["gj"] * u[..., 2]],
            axis=-1,
        )  # (B, n, 3)
        jqt = np.einsum("bni,bnij->bnj", tsum, dl)  # J_q^T tau per segment (B, n, 3)
        stat = (grad_e - jqt).reshape(b, 3 * n) - np.einsum("bij,bi->bj", jx, wrench)
        return ell0, dl, jx, stat

    def estimate_batch(self, q: Any, tau: Any) -> TwistResult:
        """Estimates for actuator positions q (N, 3n) (m) and backbone forces tau (N, 3n)."""
        qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
        ta = np.atleast_2d(np.asarray(tau, dtype=np.float64))
        n = len(self._k["Lseg"])
        if qa.shape[-1] != 3 * n or ta.shape[-1] != 3 * n or qa.ndim != 2 or ta.ndim != 2:
            raise ShapeError(f"q and tau must be (N, {3 * n}), got {qa.shape} and {ta.shape}")
        qa, ta = np.broadcast_arrays(qa, ta)
        if not (np.all(np.isfinite(qa)) and np.all(np.isfinite(ta))):
            raise InputError("q and tau must be finite")
        qa, ta = np.ascontiguousarray(qa), np.ascontiguousarray(ta)
        if self._k["kernel"] == "reference":
            return self._solve(qa, ta)
        n = qa.shape[0]
        if n <= _CHUNK:
            return self._fast(qa, ta, self._paper(qa))
        # in chunks that stay in cache (every sample's numbers are its own: the same bits)
        parts = [
            self._fast(qa[i : i + _CHUNK], ta[i : i + _CHUNK], self._paper(qa[i : i + _CHUNK]))
            for i in range(0, n, _CHUNK)
        ]
        return TwistResult(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))

    def estimate(self, q: Any, tau: Any) -> TwistResult:
        """One estimate (q, tau of shape (3n,)); the batch path with N = 1, squeezed (the
        fast path: the same bits as that sample in any batch). The paper estimator's terms
        depend on q alone and are kept for the last q (a hold costs no paper estimate)."""
        qa, ta = np.asarray(q, float)[None], np.asarray(tau, float)[None]
        if self._k["kernel"] == "reference":
            res = self.estimate_batch(qa, ta)
        else:
            if qa.shape != (1, 9) or ta.shape != (1, 9):
                raise ShapeError(f"q and tau must be (9,), got {np.shape(q)} and {np.shape(tau)}")
            if not (math.isfinite(qa[0].dot(qa[0])) and math.isfinite(ta[0].dot(ta[0]))):
                raise InputError("q and tau must be finite")
            key = qa.tobytes()
            cache = self._k["cache"]
            kv = cache.get("kv")
            if kv is None or kv[0] != key:
                kv = cache["kv"] = (key, self._paper(qa))
            res = self._fast(qa, np.ascontiguousarray(ta), kv[1])
        return TwistResult(*(getattr(res, f)[0] for f in _FIELDS))

    def _paper(self, q: Array) -> tuple[Array, Array, Array, Array]:
        """The paper estimator's terms at actuator positions q (N, 3n), functions of q
        alone (eqs. 16/17 are linear in tau): W_0 (6, N) for tau = 0, S = dW/dtau (6, 3n, N),
        valid (N,), condition (N,)."""
        loose = self._k["loose"]

        def paper(qq: Array) -> tuple[Array, Array, Array, Array]:
            psi = self._configuration(qq)[0]  # estimate_wrench_batch checks it
            res = loose.estimate_wrench_batch(psi, np.zeros_like(qq))
            return (
                np.asarray(res.wrench, float),
                np.asarray(res.sensitivity, float),
                np.asarray(res.valid, bool),
                np.asarray(res.condition, float),
            )

        out = paper(q)
        bad = ~out[2]
        if np.any(bad) and q.shape[0] > 1:
            # an exactly singular sample changes the paper's batch path for all: the valid
            # samples again without the others, each of the others alone (as estimate())
            out = tuple(np.array(a) for a in out)
            if not np.all(bad):
                for a, b in zip(out, paper(q[~bad]), strict=True):
                    a[~bad] = b
            for i in np.flatnonzero(bad):
                for a, b in zip(out, paper(q[i : i + 1]), strict=True):
                    a[i] = b[0]
        w0 = np.ascontiguousarray(out[0].T)
        sens = np.ascontiguousarray(np.moveaxis(out[1], 0, -1))
        return w0, sens, out[2], out[3]

    def _configuration(self, q: Array) -> tuple[Array, Array]:
        """psi (N, 2n) of actuator positions q (N, 3n), as ``RobotModel.configuration``, and
        per segment the ratio (3, N) of the corrected bend to the uncorrected one (1 without
        corrections): the differential part of the local q of the uncorrected arc of that
        bend is the ratio times q's. Written out, with a fixed 6 Newton steps for the smooth
        correction (the model's own loop runs until its whole batch has converged, so its
        last bits depend on the batch; 5 steps reach the rounding)."""
        prm = self._k["loose"].params
        n = q.shape[0]
        qc = q.reshape(n, 3, 3)
        loc = qc.copy()
        loc[:, 1:] -= qc[:, :-1]
        phi_eff, delta = _seg.local_bend(loc[..., 0], loc[..., 1], loc[..., 2], prm.radius)
        phi, ratio = phi_eff, np.ones((3, n))
        if self._k["corrected"]:
            f = -phi_eff
            eps = np.where(f < 0.0, (f - prm.theta_c) / prm.kappa, 0.0)
            if prm.smooth:
                for _ in range(6):
                    g, dg = _kin.effective_bend(eps, prm.kappa, prm.theta_c, True)
                    eps = eps - (g - f) / dg
            phi = -eps
            ratio = np.where(phi_eff > 0.0, phi / np.where(phi_eff > 0.0, phi_eff, 1.0), 0.0).T
        psi = np.empty((n, 6))
        # a bend past pi (no robot reaches one: the loop flags a bend past its limit first,
        # daq.pipeline) is taken at pi, so that a calibration fit's trial corrections that
        # bend a segment that far get an estimate, not an error
        psi[:, 0::2] = np.pi / 2 - np.clip(phi, -np.pi, np.pi)
        psi[:, 1::2] = delta
        return psi, ratio

    def _fast(self, q: Array, tau: Array, paper: tuple[Array, Array, Array, Array]) -> TwistResult:
        """:func:`_fast_solve` (or its compiled twin) from the start at q - c tau and the
        paper's terms."""
        k = self._k
        w0, sens, valid, cond = paper
        tt = np.ascontiguousarray(tau.T)  # (3n, N)
        w_paper = w0.copy()
        for j in range(tt.shape[0]):  # W_0 + S tau, term by term (the same bits in any batch)
            w_paper += sens[:, j] * tt[j]
        qg = q - k["comp"] * tau
        qc = np.ascontiguousarray(qg.T).reshape(3, 3, -1)  # (segment, backbone, N)
        qloc = qc.copy()
        qloc[1:] -= qc[:-1]  # local: each segment's own share of its backbones' lengths
        if k["corrected"]:  # the corrections map q to the bend; the exact model takes it
            qloc *= self._configuration(qg)[1][:, None, :]
        if k["kernel"] == "compiled":
            solve = _compiled_solve
        else:

            def solve(k: dict[str, Any], it: int, ql: Array, t: Array, *rest: Array) -> TwistResult:
                return _fast_solve(k, it, ql, t.reshape(3, 3, -1), *rest)

        res = solve(k, self.iterations, qloc, tt, w_paper, w_paper, valid, cond)
        again = np.flatnonzero(~_converged(res))
        if again.size:  # each sample's second start: the same bits alone and in a batch
            wp = np.ascontiguousarray(w_paper[:, again])
            alt = solve(
                k, self.iterations, np.ascontiguousarray(qloc[..., again]),
                np.ascontiguousarray(tt[:, again]), np.zeros_like(wp), wp, valid[again],
                cond[again],
            )  # fmt: skip
            res = _take(res, alt, again)
        return res

    def _solve(self, q: Array, tau: Array) -> TwistResult:
        """The reference Newton from the paper's estimate, then from W = 0 where that did
        not converge (the module doc)."""
        res = self._solve_from(q, tau, True)
        again = np.flatnonzero(~_converged(res))
        if again.size:
            res = _take(res, self._solve_from(q[again], tau[again], False), again)
        return res

    def _solve_from(self, q: Array, tau: Array, paper_start: bool) -> TwistResult:
        k = self._k
        n, pc = len(k["Lseg"]), k["p"]
        ne = n * pc  # elements
        m = 3 * ne  # curvature unknowns
        nk = 2 * n  # kinematic rows
        bsz = q.shape[0]
        u, w_paper, qloc, valid, cond = self._start(q, tau)
        w = w_paper.copy() if paper_start else np.zeros_like(w_paper)
        tsum = np.cumsum(tau.reshape(bsz, n, 3)[:, ::-1], axis=1)[:, ::-1]
        tsum = np.repeat(tsum, pc, axis=1)  # per element: the forces through it
        r = k["r"]
        eye = np.eye(m)
        for _ in range(self.iterations):
            jac, f, dl = self._newton_system(u, w, tsum, qloc, eye)
            step = _lin_solve(jac, -f[..., None])[..., 0]
            du = step[:, :m].reshape(bsz, ne, 3)
            # trust region: no element turns by more than MAX_STEP_RAD in one iteration
            turn = np.max(np.abs(du) * k["L"][:, None], axis=(-1, -2))
            scale = np.minimum(1.0, MAX_STEP_RAD / np.maximum(turn, 1e-300))
            u = u + scale[:, None, None] * du
            w = w + scale[:, None] * step[:, m:]
        # the last Newton matrix (at the previous iterate: the step was the last
        # correction) gives the sensitivities; the residual is that iterate's
        # dW/dtau: F(z, tau) = 0 -> dz/dtau = -jac^-1 dF/dtau
        nj = 3 * n
        dfdt = np.zeros((bsz, nk + m, nj))
        # statics: -J_q^T (coupled: tau_ti acts on every element of the segments k <= t)
        for e in range(ne):
            rows = slice(nk + 3 * e, nk + 3 * e + 3)
            for t in range(e // pc, n):
                dfdt[:, rows, 3 * t : 3 * t + 3] = -np.swapaxes(dl[:, e], -1, -2)
        # kinematics: qloc = diff(q - c tau): d/dtau of -P qloc / r
        comp = k["comp"].reshape(n, 3)
        for t in range(n):
            dfdt[:, 2 * t : 2 * t + 2, 3 * t : 3 * t + 3] += _DIFF * comp[t] / r
            if t + 1 < n:
                dfdt[:, 2 * (t + 1) : 2 * t + 4, 3 * t : 3 * t + 3] -= _DIFF * comp[t] / r
        # d F / d log(stiffness): EI, GJ (statics), compliance (kinematics)
        lg = k["L"]
        dfdp = np.zeros((bsz, nk + m, 3 * n))
        for e in range(ne):
            row, t = nk + 3 * e, e // pc
            dfdp[:, row, t] = lg[e] * k["ei"][e] * u[:, e, 0]
            dfdp[:, row + 1, t] = lg[e] * k["ei"][e] * u[:, e, 1]
            dfdp[:, row + 2, n + t] = lg[e] * k["gj"][e] * u[:, e, 2]
        for t in range(n):
            ct = comp[t] * tau.reshape(bsz, n, 3)[:, t]  # (B, 3)
            dfdp[:, 2 * t : 2 * t + 2, 2 * n + t] += ct @ _DIFF.T / r
            if t + 1 < n:
                dfdp[:, 2 * t + 2 : 2 * t + 4, 2 * n + t] -= ct @ _DIFF.T / r
        sol = _lin_solve(jac, -np.concatenate([dfdt, dfdp], axis=-1))
        sens = sol[:, m:, :nj]
        msens = sol[:, m:, nj:]
        # residual: kinematic rows in rad, statics rows as curvature (1/m): / (EI L)
        norm = np.concatenate([np.ones(nk), np.repeat(1.0 / (k["ei"] * k["L"]), 3)])
        resid = np.max(np.abs(f) * norm, axis=-1)
        curv = u.reshape(bsz, n, pc, 3).mean(axis=2)  # per segment: the mean over elements
        stable = _stable(jac[:, :nk, :m], jac[:, nk:, :m])
        ok = stable & (resid < CONVERGED)
        wout = np.where(ok[:, None], w, w_paper)
        return TwistResult(wout, curv, sens, msens, resid, w_paper, valid & ok, cond, stable, w)

    def _newton_system(
        self, u: Array, w: Array, tsum: Array, qloc: Array, eye: Array
    ) -> tuple[Array, Array, Array]:
        """Newton matrix (B, 2n + 3np + 6, same), residual and the backbone length
        derivatives dl (B, n p, 3, 3) at (u, W). Unknowns (u of every element, W); rows:
        2n kinematic (rad), 3 n p statics (as dE/du)."""
        k = self._k
        n, pc = len(k["Lseg"]), k["p"]
        ne = n * pc
        m = 3 * ne
        nk = 2 * n
        bsz = u.shape[0]
        r = k["r"]
        # base point and m forward-difference points in one pass
        up = np.repeat(u.reshape(bsz, 1, m), m + 1, axis=1)
        up[:, 1:] += _H_REAL * eye
        upf = up.reshape(bsz * (m + 1), ne, 3)
        wr = np.repeat(w, m + 1, axis=0)
        ts = np.repeat(tsum, m + 1, axis=0)
        ell, dl, jx, stat = self._terms(upf, ts, wr)
        ell0 = ell.reshape(bsz, m + 1, n, pc, 3)[:, 0].sum(axis=2)  # per segment
        dl0 = dl.reshape(bsz, m + 1, ne, 3, 3)[:, 0]
        jx0 = jx.reshape(bsz, m + 1, 6, m)[:, 0]
        st = stat.reshape(bsz, m + 1, m)
        f = np.empty((bsz, nk + m))
        jac = np.zeros((bsz, nk + m, nk + m))
        kin = np.einsum("ci,bni->bnc", _DIFF, ell0 - qloc) / r  # (B, n, 2)
        f[:, :nk] = kin.reshape(bsz, nk)
        dk = np.einsum("ci,bniv->bncv", _DIFF, dl0) / r  # (B, n p, 2, 3)
        for e in range(ne):
            t = e // pc
            jac[:, 2 * t : 2 * t + 2, 3 * e : 3 * e + 3] = dk[:, e]
        f[:, nk:] = st[:, 0]
        jac[:, nk:, :m] = np.swapaxes((st[:, 1:] - st[:, :1]) / _H_REAL, -1, -2)
        jac[:, nk:, m:] = -np.swapaxes(jx0, -1, -2)
        return jac, f, dl0


def _lin_solve(a: Array, b: Array) -> Array:
    """a^-1 b (batched); where some a is exactly singular (a straight robot, where the
    wrench is not observable: eq. 16's case) the pseudo-inverse for that sample."""
    try:
        return np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        out = np.empty(np.broadcast_shapes(a.shape[:-2], b.shape[:-2]) + b.shape[-2:])
        for i in range(a.shape[0]):  # sample by sample: each the same as alone
            try:
                out[i] = np.linalg.solve(a[i], b[i])
            except np.linalg.LinAlgError:
                out[i] = np.linalg.pinv(a[i]) @ b[i]
        return out


def _converged(res: TwistResult) -> Array:
    """(B,) where the iterations reached a converged, stable state."""
    return res.stable & (res.residual < CONVERGED)


def _take(res: TwistResult, alt: TwistResult, idx: Array) -> TwistResult:
    """``res`` with its samples ``idx`` from ``alt`` (those samples, in order) where
    ``alt`` converged (new arrays: ``res``'s may be shared, as the paper's condition)."""
    ok = _converged(alt)
    if not ok.any():
        return res
    dst, src = idx[ok], np.flatnonzero(ok)
    out = []
    for name in _FIELDS:
        a = np.array(getattr(res, name))
        a[dst] = getattr(alt, name)[src]
        out.append(a)
    return TwistResult(*out)


def _stable(kin: Array, stat: Array) -> Array:
    """(B,) True where the statics Jacobian ``stat`` (B, m, m) is positive definite on the
    null space of the kinematic rows ``kin`` (B, k, m) (its symmetric part)."""
    _, sv, vt = np.linalg.svd(kin)
    z = np.swapaxes(vt[:, kin.shape[1] :, :], -1, -2)  # (B, m, m - k)
    red = np.swapaxes(z, -1, -2) @ stat @ z
    red = 0.5 * (red + np.swapaxes(red, -1, -2))
    return np.all(np.linalg.eigvalsh(red) > 0.0, axis=-1) & (sv[:, -1] > 0.0)


_FIELDS = (
    "wrench",
    "curvature",
    "sensitivity",
    "model_sensitivity",
    "residual",
    "paper_wrench",
    "valid",
    "condition",
    "stable",
    "twist_wrench",
)


# ---------------------------------------------------------------------------------------
# The fast path (one element per segment): structure of arrays, the batch on the last
# axis, every reduction written out (a[0] + a[1] + a[2]), so that each sample's numbers
# are the same bits whatever the batch around it (numpy's own sums change their order
# with the layout); one LAPACK solve per sample and step.
_HP = np.zeros((3, 3, 10, 1))  # the 9 difference points: component, segment, point
_HP[[0, 1, 2] * 3, np.repeat(np.arange(3), 3), np.arange(1, 10)] = _H_REAL
_HP4 = np.zeros((3, 1, 4, 1))  # a segment's own points: u and its 3 differences
_HP4[[0, 1, 2], 0, [1, 2, 3]] = _H_REAL
# point j of the 10 takes segment s's own point _GJ[s, j] (0: unperturbed)
_GS = np.arange(3)[:, None]
_GJ = np.array(
    [[1 + (j - 1) % 3 if j and (j - 1) // 3 == s else 0 for j in range(10)] for s in range(3)]
)
_GATHER = 16  # from this batch size on, a segment's own terms at 4 points, then gathered
_KI = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])  # skew(w) = w[_KI] * _KS
_KS = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])[:, :, None, None, None]
# series of A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3 and dB/dt^2, dC/dt^2
# in x = t^2 (three terms: below x = 1e-4 the next is under 1e-16 of the value)
_SER = np.array(
    [
        [1.0, -1.0 / 6.0, 1.0 / 120.0],
        [0.5, -1.0 / 24.0, 1.0 / 720.0],
        [1.0 / 6.0, -1.0 / 120.0, 1.0 / 5040.0],
        [-1.0 / 24.0, 1.0 / 360.0, -1.0 / 13440.0],
        [-1.0 / 120.0, 1.0 / 2520.0, -1.0 / 120960.0],
    ]
)[:, :, None, None, None]


def _cross(a: Array, b: Array) -> Array:
    """a x b along axis 0 (broadcasting the rest)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a[1] * b[2], a[2] * b[1], out=out[0])
    np.subtract(a[2] * b[0], a[0] * b[2], out=out[1])
    np.subtract(a[0] * b[1], a[1] * b[0], out=out[2])
    return out


def _sum3(a: Array) -> Array:
    """a[0] + a[1] + a[2]: a sum over axis 0 in a fixed order."""
    return a[0] + a[1] + a[2]


def _fast_local(
    k: dict[str, Any], up: Array, tsum: Array
) -> tuple[Array, Array, Array, Array, Array, Array, Array]:
    """Each segment's own terms at curvatures up (3 components, 3 segments, P, B): its
    rotation and end position (the segment exponential), dp/du, the angular velocity per
    du (L J_l), J_q^T tau (3, 3, P, B), the helix factor sqrt(lin^2 + tw^2) and the length
    derivatives dl (3 vars, 3 backbones, 3, P, B)."""
    ls = k["Ls"]  # (3, 1, 1)
    w = up * ls
    ww = w[:, None] * w[None, :]  # (3, 3, S, P, B)
    t2 = ww[0, 0] + ww[1, 1] + ww[2, 2]
    small = t2 < 1e-4
    ts = np.where(small, 1.0, t2)
    t = np.sqrt(ts)
    st = np.sin(t)
    closed = np.empty((5, *t2.shape))
    np.divide(st, t, out=closed[0])
    np.divide(1.0 - np.cos(t), ts, out=closed[1])
    np.divide(t - st, ts * t, out=closed[2])
    t2s = 2.0 * ts
    np.divide(closed[0] - 2.0 * closed[1], t2s, out=closed[3])
    np.divide(closed[1] - 3.0 * closed[2], t2s, out=closed[4])
    series = _SER[:, 0] + t2 * (_SER[:, 1] + t2 * _SER[:, 2])
    a_, b_, c_, db, dc = np.where(small, series, closed)
    kw = w[_KI] * _KS  # skew(w)
    rot = a_ * kw + b_ * ww  # exp(w^) = (1 - B t^2) I + A w^ + B w w^T
    dg = 1.0 - b_ * t2
    rot[0, 0] += dg
    rot[1, 1] += dg
    rot[2, 2] += dg
    jl = b_ * kw + c_ * ww  # left Jacobian (1 - C t^2) I + B w^ + C w w^T
    dg = 1.0 - c_ * t2
    jl[0, 0] += dg
    jl[1, 1] += dg
    jl[2, 2] += dg
    pos = jl[:, 2] * ls  # p = L J_l e3
    v1 = np.empty_like(w)
    v1[0] = w[1]
    np.negative(w[0], out=v1[1])
    v1[2] = 0.0
    v2 = w * w[2]
    v2[2] -= t2
    dp = (2.0 * (db * v1 + dc * v2))[:, None] * w[None, :]  # d(J_l e3)/dw (3, 3, ...)
    dp[0, 1] += b_
    dp[1, 0] -= b_
    cz = c_ * w[2]
    dp[0, 0] += cz
    dp[1, 1] += cz
    cw = c_ * w
    dp[0, 2] += cw[0]
    dp[1, 2] += cw[1]
    dp[2, 0] -= 2.0 * cw[0]
    dp[2, 1] -= 2.0 * cw[1]
    dpdu = dp * k["Ls2"]
    wloc = jl * ls
    # helix lengths of the backbones (3 backbones, S, P, B) and their derivatives
    lin = 1.0 + (up[0] * k["rSA"] - up[1] * k["rCA"])
    tw = k["r"] * up[2]
    cc = np.sqrt(lin * lin + tw * tw)
    g = ls / cc
    gl = g * lin
    dl = np.empty((3, *cc.shape))
    dl[0] = gl * k["rSA"]
    dl[1] = gl * k["nrCA"]
    dl[2] = g * tw * k["r"]
    prod = dl * tsum[None, :, :, None]
    jqt = prod[:, 0] + prod[:, 1] + prod[:, 2]  # J_q^T tau (3, S, P, B)
    return rot, pos, dpdu, wloc, jqt, cc, dl


def _fast_eval(
    k: dict[str, Any], u: Array, wf: Array, wm: Array, tsum: Array
) -> tuple[Array, Array, Array, Array]:
    """At curvatures u (3 components, 3 segments, B) and its 9 forward differences (10
    points): the statics residual dE/du - J_q^T tau - J_x^T W (3, 3, 10, B), and at u the
    backbone lengths ell - L (3 backbones, 3 segments, B), their derivatives dl (3 vars,
    3 backbones, 3, B) and J_x (6, 9, B) (columns 3 segment + component). W = (wf, wm)
    (3, B) each, tsum (3 backbones, 3 segments, B) the summed backbone forces. The same
    equations as :meth:`TwistModel._terms`, with J_x^T W as f_t . dp_t/du + m_t . dw_t/du
    (the force and the moment about segment t's end disk in its base frame).

    A segment's own terms differ between the 10 points only where its own curvature is
    perturbed: for a larger batch they are computed at 4 points (u and its 3 differences)
    and gathered, the same numbers (each is u + 0 or u + h either way) with 12 segment
    evaluations instead of 30."""
    up = u[:, :, None] + _HP  # the point and its 9 forward differences
    if u.shape[-1] >= _GATHER:
        loc = _fast_local(k, u[:, :, None] + _HP4, tsum)
        rot, pos, dpdu, wloc, jqt = (a[..., _GS, _GJ, :] for a in loc[:5])
        cc0, dl0 = loc[5][:, :, 0], loc[6][:, :, :, 0]
    else:
        rot, pos, dpdu, wloc, jqt, cc, dl = _fast_local(k, up, tsum)
        cc0, dl0 = cc[:, :, 0], dl[:, :, :, 0]
    ls = k["Ls"]
    # the chain: base rotations Rb_t (3, 3, S, P, B) and end-disk positions (3, S, P, B)
    r1 = rot[:, :, 0]
    pe0 = pos[:, 0]
    pe1 = pe0 + r1[:, 0] * pos[0, 1] + r1[:, 1] * pos[1, 1] + r1[:, 2] * pos[2, 1]
    r2 = r1[:, 0, None] * rot[0, :, 1] + r1[:, 1, None] * rot[1, :, 1]
    r2 += r1[:, 2, None] * rot[2, :, 1]
    tip = pe1 + r2[:, 0] * pos[0, 2] + r2[:, 1] * pos[1, 2] + r2[:, 2] * pos[2, 2]
    rbs = np.empty_like(rot)
    rbs[:, :, 0] = k["eye"]
    rbs[:, :, 1] = r1
    rbs[:, :, 2] = r2
    lever = np.empty_like(pos)  # tip - end disk
    np.subtract(tip, pe0, out=lever[:, 0])
    np.subtract(tip, pe1, out=lever[:, 1])
    lever[:, 2] = 0.0
    # J_x^T W per segment: f = Rb^T W_f, m = Rb^T (W_m + lever x W_f)
    wf3, wm3 = wf[:, None, None], wm[:, None, None]
    f = rbs[0] * wf3[0] + rbs[1] * wf3[1] + rbs[2] * wf3[2]
    mom = wm3 + _cross(lever, wf3)
    m = rbs[0] * mom[0] + rbs[1] * mom[1] + rbs[2] * mom[2]
    gw = dpdu[0] * f[0] + dpdu[1] * f[1] + dpdu[2] * f[2]
    gw += wloc[0] * m[0] + wloc[1] * m[1] + wloc[2] * m[2]
    stat = k["gs"] * up - jqt - gw
    # point 0: lengths, their derivatives and J_x (the twist of the tip per du)
    ell = ls[:, 0] * (cc0 - 1.0)
    rb0, wl0, dp0, lv0 = rbs[:, :, :, 0], wloc[:, :, :, 0], dpdu[:, :, :, 0], lever[:, :, 0]
    om = rb0[:, 0, None] * wl0[0] + rb0[:, 1, None] * wl0[1] + rb0[:, 2, None] * wl0[2]
    vv = rb0[:, 0, None] * dp0[0] + rb0[:, 1, None] * dp0[1] + rb0[:, 2, None] * dp0[2]
    vv += _cross(om, lv0[:, None])
    jx = np.concatenate([vv, om]).transpose(0, 2, 1, 3).reshape(6, 9, -1)
    return stat, ell, dl0, jx


def _fast_solve(
    k: dict[str, Any],
    iterations: int,
    qloc: Array,
    tau: Array,
    w_start: Array,
    w_paper: Array,
    valid: Array,
    cond: Array,
) -> TwistResult:
    """Newton from the bends of qloc (3 segments, 3 backbones, B: the local, uncorrected
    equivalent displacements less the backbones' strain) and the wrench w_start (6, B);
    tau (3 segments, 3 backbones, B); the paper's W (6, B) the fallback. The same
    equations, trust region, residual and outputs as :meth:`TwistModel._solve_from` with
    one element per segment."""
    bsz = qloc.shape[-1]
    r = k["r"]
    lr = (k["Lseg"] * r)[:, None]
    ql = qloc.transpose(1, 0, 2)  # (backbone, segment, B)
    sx = ql[0] * _SA[0] + ql[1] * _SA[1] + ql[2] * _SA[2]
    cx = ql[0] * _CA[0] + ql[1] * _CA[1] + ql[2] * _CA[2]
    u = np.stack([(2.0 / 3.0) * sx / lr, (-2.0 / 3.0) * cx / lr, np.zeros_like(sx)])
    w = w_start.copy()
    tb = tau.transpose(1, 0, 2)
    tsum = tb.copy()  # the forces through each segment (backbone, segment, B)
    tsum[:, 1] += tsum[:, 2]
    tsum[:, 0] += tsum[:, 1]
    dd = (_DIFF / r)[:, :, None, None]  # the differential combinations, in rad
    jac = np.zeros((bsz, 15, 15))
    f = np.empty((bsz, 15))
    fk = f[:, :6].reshape(bsz, 3, 2)  # views: kinematic rows (segment, combination)
    fs = f[:, 6:].reshape(bsz, 3, 3)  # statics rows (segment, component)
    for _ in range(iterations):
        stat, ell, dl0, jx = _fast_eval(k, u, w[:3], w[3:], tsum)
        e = ell - ql
        fk[...] = (dd[:, 0] * e[0] + dd[:, 1] * e[1] + dd[:, 2] * e[2]).T  # (B, S, 2)
        dk = dd[:, 0, None] * dl0[None, :, 0] + dd[:, 1, None] * dl0[None, :, 1]
        dk += dd[:, 2, None] * dl0[None, :, 2]  # (2 rows, 3 vars, S, B)
        for s in range(3):
            jac[:, 2 * s : 2 * s + 2, 3 * s : 3 * s + 3] = dk[:, :, s].transpose(2, 0, 1)
        fd = (stat[:, :, 1:] - stat[:, :, :1]) / _H_REAL  # (var, segment, 9, B)
        jac[:, 6:, :9] = fd.transpose(3, 1, 0, 2).reshape(bsz, 9, 9)
        jac[:, 6:, 9:] = -jx.transpose(2, 1, 0)
        fs[...] = stat[:, :, 0].T
        step = _lin_solve(jac, -f[..., None])[..., 0]  # (B, 15)
        du = step[:, :9].reshape(bsz, 3, 3).transpose(2, 1, 0)  # (component, segment, B)
        turn = np.max(np.abs(du) * k["Ls"][:, :, 0], axis=(0, 1))
        scale = np.minimum(1.0, MAX_STEP_RAD / np.maximum(turn, 1e-300))
        u = u + scale * du
        w = w + scale * step[:, 9:].T
    # dW/dtau and dW/d(log stiffness) from the last Newton matrix (as the reference)
    dfdt = np.zeros((bsz, 15, 9))
    dfdp = np.zeros((bsz, 15, 9))
    comp = k["comp"].reshape(3, 3)
    ur = u * k["gs"][:, :, 0]  # L EI u_x, L EI u_y, L GJ u_z (component, segment, B)
    for e in range(3):
        blk = -dl0[:, :, e].transpose(2, 0, 1)  # (B, var, backbone)
        for t in range(e, 3):
            dfdt[:, 6 + 3 * e : 9 + 3 * e, 3 * t : 3 * t + 3] = blk
        dfdp[:, 6 + 3 * e, e] = ur[0, e]
        dfdp[:, 7 + 3 * e, e] = ur[1, e]
        dfdp[:, 8 + 3 * e, 3 + e] = ur[2, e]
    for t in range(3):
        dfdt[:, 2 * t : 2 * t + 2, 3 * t : 3 * t + 3] += _DIFF * comp[t] / r
        ct = comp[t][:, None] * tau[t]  # (backbone, B)
        dc = (_DIFF[:, 0, None] * ct[0] + _DIFF[:, 1, None] * ct[1] + _DIFF[:, 2, None] * ct[2]) / r
        dfdp[:, 2 * t : 2 * t + 2, 6 + t] += dc.T
        if t + 1 < 3:
            dfdt[:, 2 * t + 2 : 2 * t + 4, 3 * t : 3 * t + 3] -= _DIFF * comp[t] / r
            dfdp[:, 2 * t + 2 : 2 * t + 4, 6 + t] -= dc.T
    sol = _lin_solve(jac, -np.concatenate([dfdt, dfdp], axis=-1))
    resid = np.max(np.abs(f) * k["rnorm"], axis=-1)
    stable = _fast_stable(dk, fd)
    ok = stable & (resid < CONVERGED)
    wt = w.T.copy()
    wp = w_paper.T
    wout = np.where(ok[:, None], wt, wp)
    curv = u.transpose(2, 1, 0).copy()
    return TwistResult(
        wout, curv, sol[:, 9:, :9], sol[:, 9:, 9:], resid, wp.copy(), valid & ok, cond, stable, wt
    )


def _fast_stable(dk: Array, fd: Array) -> Array:
    """:func:`_stable` for one element per segment: the kinematic rows dk (2, 3 vars,
    3 segments, B) are block diagonal, so the null space is one vector per segment (the
    cross product of its two rows), and positive definiteness of the 3 x 3 reduced
    symmetric stiffness is Sylvester's criterion; fd (var, segment, 9 columns, B) the
    statics Jacobian."""
    nv = _cross(dk[0], dk[1])  # (var, segment, B)
    nn = np.sqrt(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2])
    full = (nn[0] > 0.0) & (nn[1] > 0.0) & (nn[2] > 0.0)
    nv = nv / np.where(nn > 0.0, nn, 1.0)
    h = fd.reshape(3, 3, 3, 3, -1)  # (var i, segment i, segment j, var j, B)
    t1 = nv[0][:, None, None] * h[0] + nv[1][:, None, None] * h[1] + nv[2][:, None, None] * h[2]
    nt = nv.transpose(1, 0, 2)[None]  # (1, segment j, var j, B)
    p = t1 * nt
    red = p[:, :, 0] + p[:, :, 1] + p[:, :, 2]  # (segment i, segment j, B)
    red = 0.5 * (red + red.transpose(1, 0, 2))
    d1 = red[0, 0]
    d2 = red[0, 0] * red[1, 1] - red[0, 1] * red[1, 0]
    d3 = (
        red[0, 0] * (red[1, 1] * red[2, 2] - red[1, 2] * red[2, 1])
        - red[0, 1] * (red[1, 0] * red[2, 2] - red[1, 2] * red[2, 0])
        + red[0, 2] * (red[1, 0] * red[2, 1] - red[1, 1] * red[2, 0])
    )
    return (d1 > 0.0) & (d2 > 0.0) & (d3 > 0.0) & full


# ---------------------------------------------------------------------------------------
# The compiled kernel (numba, the ``twist`` extra): ``_twist_jit.solve_batch``.
_METHODS = ("compiled", "fast", "reference")
_JIT: dict[str, Any] = {}  # "module": the kernel's module or None; "warm": compiled


def _jit_module() -> Any:
    """``_twist_jit`` if numba imports, else None (and a one-line warning, once)."""
    if "module" not in _JIT:
        try:
            from continuum_wrench.estimation import _twist_jit
        except ImportError as exc:
            _JIT["module"] = None
            warnings.warn(
                f"twist estimator: numba unavailable ({exc}); using the numpy fast path "
                "(3-4 ms an estimate; the reference Newton for more than one element per "
                "segment, 12-16 ms): pip install 'continuum-wrench[twist]'",
                RuntimeWarning,
                stacklevel=4,
            )
        else:
            _JIT["module"] = _twist_jit
    return _JIT["module"]


def compiled_available() -> bool:
    """Whether the compiled kernel (numba) is there: ``method="compiled"`` runs it."""
    return _jit_module() is not None


def _kernel(method: str, pieces: int) -> str:
    if method == "reference":
        return "reference"
    if method == "compiled" and _jit_module() is not None:
        return "compiled"  # any pieces: solve_batch (1) or solve_batch_pieces
    return "fast" if pieces == 1 else "reference"  # numpy: the fast path has one element


def _jit_consts(k: dict[str, Any]) -> tuple[Any, ...]:
    """The kernel's constants from the model's terms (kept in k)."""
    if "jit" not in k:
        if k["p"] == 1:
            st = np.ascontiguousarray(k["gs"][:, :, 0, 0])  # (component, segment)
            rnorm = k["rnorm"]
        else:  # per element, as the reference's statics and residual
            st = np.ascontiguousarray(
                np.stack([k["L"] * k["ei"], k["L"] * k["ei"], k["L"] * k["gj"]])
            )  # (component, element)
            rnorm = np.concatenate([np.ones(6), np.repeat(1.0 / (k["ei"] * k["L"]), 3)])
        k["jit"] = (
            np.ascontiguousarray(k["Lseg"], dtype=np.float64),
            float(k["r"]),
            st,
            np.ascontiguousarray(k["comp"].reshape(3, 3)[:, 0]),
            np.ascontiguousarray(rnorm),
            np.ascontiguousarray(_DIFF),
            np.ascontiguousarray(_SA),
            np.ascontiguousarray(_CA),
            np.ascontiguousarray(_SER[:, :, 0, 0, 0]),
        )
    return k["jit"]


def _compiled_solve(
    k: dict[str, Any],
    iterations: int,
    qloc: Array,
    tt: Array,
    w_start: Array,
    w_paper: Array,
    valid: Array,
    cond: Array,
) -> TwistResult:
    """:func:`_fast_solve`'s inputs (qloc (segment, backbone, N), tt (9, N), w_start and
    w_paper (6, N)) through the compiled kernel: the same outputs."""
    jit = _jit_module()
    n = qloc.shape[-1]
    ql = np.ascontiguousarray(qloc.transpose(2, 0, 1))
    ta = np.ascontiguousarray(tt.T).reshape(n, 3, 3)
    wp = np.ascontiguousarray(w_paper.T)
    ws = np.ascontiguousarray(w_start.T)
    twist_w = np.empty((n, 6))
    curv = np.empty((n, 3, 3))
    sens = np.empty((n, 6, 9))
    msens = np.empty((n, 6, 9))
    resid = np.empty(n)
    stable = np.empty(n, dtype=np.bool_)
    ok = np.empty(n, dtype=np.bool_)
    ls, r, gs, comp, rnorm, diff, sa, ca, ser = _jit_consts(k)
    if k["p"] == 1:
        jit.solve_batch(
            ql, ta, ws, ls, r, gs, comp, rnorm, diff, sa, ca, ser, int(iterations),
            _H_REAL, MAX_STEP_RAD, CONVERGED, twist_w, curv, sens, msens, resid, stable, ok,
        )  # fmt: skip
    else:
        jit.solve_batch_pieces(
            ql, ta, ws, ls, int(k["p"]), r, gs, comp, rnorm, diff, sa, ca, ser,
            int(iterations), _H_REAL, MAX_STEP_RAD, CONVERGED, twist_w, curv, sens, msens,
            resid, stable, ok,
        )  # fmt: skip
    wout = np.where(ok[:, None], twist_w, wp)
    return TwistResult(wout, curv, sens, msens, resid, wp.copy(), valid & ok, cond, stable, twist_w)


def _warm_up(pieces: int = 1) -> float:
    """Compile the kernel for one element per segment (``solve_batch``) or for more
    (``solve_batch_pieces``, one for every count) (numba's cache: a load) with one sample;
    seconds taken."""
    flag = "warm" if pieces == 1 else "warm_pieces"
    if _JIT.get(flag) or _jit_module() is None:
        return 0.0
    t0 = time.perf_counter()
    from continuum_wrench.estimation.model import RobotModel

    m = RobotModel.reference()
    _JIT[flag] = True  # the model below does not warm up again
    try:
        TwistModel(m, method="compiled", iterations=1, pieces=1 if pieces == 1 else 2).estimate(
            m.joint_values(np.radians([60.0, 0.0, 45.0, 90.0, 30.0, 180.0])), np.full(9, -1.0)
        )
    except ContinuumWrenchError:
        _JIT[flag] = False
        raise
    except Exception as exc:
        _JIT[flag] = False
        import numba
        from numba.core.errors import NumbaError

        # numba's own (typing, lowering) and a cache it cannot write; anything else is ours
        if not isinstance(exc, NumbaError) and not (
            isinstance(exc, RuntimeError) and "cache" in str(exc)
        ):
            raise
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise DependencyMissingError(
            f"twist estimator: the compiled kernel did not compile with numba "
            f"{numba.__version__} and numpy {np.__version__} ({type(exc).__name__}: {first}); "
            "install the versions the 'twist' extra pins (pip install "
            "'continuum-wrench[twist]'), point NUMBA_CACHE_DIR at a writable directory, or "
            "uninstall numba for the numpy path"
        ) from exc
    except BaseException:
        _JIT[flag] = False
        raise
    return time.perf_counter() - t0
