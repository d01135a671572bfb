"""The robot model: parameters, configuration file, and the public estimation API.

``RobotModel`` is an immutable description of an n-segment multi-backbone continuum robot
(MODEL.md) whose methods are the paper's equations, vectorised over leading batch
dimensions. Angles in radians, lengths in metres, forces in newtons.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import partial
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.errors import BadValueError, InputError, OutOfRangeError, ShapeError
from continuum_wrench.estimation import _fast
from continuum_wrench.estimation import energy as _energy
from continuum_wrench.estimation import kinematics as _kin
from continuum_wrench.estimation import segment_kernel as _k
from continuum_wrench.estimation import statics as _statics
from continuum_wrench.estimation._validate import as_array, broadcast_lead
from continuum_wrench.estimation.kinematics import THETA_0, Array, Params

__all__ = ["MAX_SEGMENTS", "RobotModel", "Segment"]

#: the most segments a robot file may have: the rig's wire protocol and the acquisition
#: service (``actuation.backend.BackendConfig``) take 1..16; larger files are refused at load
MAX_SEGMENTS = 16

_ROBOT_KEYS = ("pitch_radius_m",)
_ROBOT_OPT = ("name", "gravity_m_s2", "use_corrections")
_EST_OPT = ("max_condition", "tau_error_n")
_SEG_KEYS = ("length_m", "outer_diameter_m", "inner_diameter_m", "youngs_modulus_pa")
_SEG_OPT = ("mass_per_length_kg_m", "bend_limit_deg", "kappa", "theta_c_deg")


@dataclass(frozen=True)
class Segment:
    """One segment (MODEL.md, Table II). Primary and secondary backbones are the same tube."""

    length_m: float
    outer_diameter_m: float
    inner_diameter_m: float
    youngs_modulus_pa: float = 62.0e9
    mass_per_length_kg_m: float = 0.0
    bend_limit_rad: float = math.pi / 2
    kappa: float = 1.0
    theta_c_rad: float = 0.0

    @property
    def second_moment_m4(self) -> float:
        """I = pi (D^4 - d^4) / 64."""
        return math.pi * (self.outer_diameter_m**4 - self.inner_diameter_m**4) / 64.0

    @property
    def bending_stiffness_nm2(self) -> float:
        """E I of one backbone."""
        return self.youngs_modulus_pa * self.second_moment_m4

    @staticmethod
    def from_table(table: Mapping[str, Any], where: str) -> Segment:
        """A segment from a ``[[segment]]`` TOML table (units in key names)."""
        schema.check_keys(table, where, _SEG_KEYS, _SEG_OPT)
        metres = "lengths are in metres"
        length = schema.number(table, "length_m", where, lo=1e-4, hi=2.0, hint=metres)
        outer = schema.number(
            table, "outer_diameter_m", where, lo=1e-6, hi=0.05, lo_open=True, hint=metres
        )
        inner = schema.number(table, "inner_diameter_m", where, lo=0.0, hi=0.05, hint=metres)
        if inner >= outer:
            raise BadValueError(
                f"{where}.inner_diameter_m = {inner:g} must be smaller than "
                f"outer_diameter_m = {outer:g}"
            )
        e_mod = schema.number(
            table,
            "youngs_modulus_pa",
            where,
            lo=1e6,
            hi=1e13,
            hint="Young's modulus is in pascals (62 GPa = 62.0e9)",
        )
        mass = schema.number(table, "mass_per_length_kg_m", where, default=0.0, lo=0.0, hi=10.0)
        limit = schema.number(
            table, "bend_limit_deg", where, default=90.0, lo=0.0, hi=180.0, lo_open=True
        )
        kappa = schema.number(table, "kappa", where, default=1.0, lo=0.5, hi=2.0)
        theta_c = schema.number(table, "theta_c_deg", where, default=0.0, lo=-45.0, hi=45.0)
        return Segment(
            length, outer, inner, e_mod, mass, math.radians(limit), kappa, math.radians(theta_c)
        )


@dataclass(frozen=True)
class RobotModel:
    """An n-segment multi-backbone continuum robot (Xu & Simaan 2010).

    Build one with :meth:`reference`, :meth:`from_toml` or :meth:`from_dict`. ``corrected``
    selects the kappa/theta_c joint-space corrections (eqs. 25-26 as read in MODEL.md) in
    J_nq, the joint values and the energy; J_nx is never corrected.
    """

    segments: tuple[Segment, ...]
    pitch_radius_m: float = 3.0e-3
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    corrected: bool = False
    max_condition: float = 1.0e7
    tau_error_n: float = 4.903325e-3
    name: str = "robot"
    #: "dead_band" (the MODEL.md reading of eq. 25) or "smooth" (see kinematics.effective_bend)
    correction_shape: str = "dead_band"
    _params: Params = field(init=False, repr=False, compare=False)
    _lower: Array = field(init=False, repr=False, compare=False)
    _upper: Array = field(init=False, repr=False, compare=False)
    _fast_consts: _fast.Consts = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.segments) < 1:
            raise InputError("a robot needs at least one segment")
        if self.correction_shape not in ("dead_band", "smooth"):
            raise InputError(
                f"correction_shape must be 'dead_band' or 'smooth', got {self.correction_shape!r}"
            )
        segs = self.segments
        kappa = np.array([s.kappa if self.corrected else 1.0 for s in segs])
        theta_c = np.array([s.theta_c_rad if self.corrected else 0.0 for s in segs])
        params = Params(
            length=np.array([s.length_m for s in segs]),
            ei=np.array([s.bending_stiffness_nm2 for s in segs]),
            kappa=kappa,
            theta_c=theta_c,
            mass=np.array([s.mass_per_length_kg_m for s in segs]),
            radius=float(self.pitch_radius_m),
            gravity=np.array(self.gravity_m_s2, dtype=float),
            smooth=self.corrected and self.correction_shape == "smooth",
        )
        limits = np.array([s.bend_limit_rad for s in segs])
        object.__setattr__(self, "_params", params)
        object.__setattr__(self, "_lower", THETA_0 - limits)
        object.__setattr__(self, "_upper", THETA_0 + limits)
        object.__setattr__(self, "_fast_consts", _fast.consts(self))

    # ------------------------------------------------------------------ construction
    @classmethod
    def reference(cls, corrected: bool = False) -> RobotModel:
        """The paper's Table II robot (SI, gravity off, ideal kinematics unless ``corrected``)."""
        text = resources.files("continuum_wrench.data").joinpath("reference_robot.toml")
        data = schema.loads_toml(text.read_text(encoding="utf-8"), "reference_robot.toml")
        model = cls.from_dict(data, source="reference_robot.toml")
        return replace(model, corrected=corrected)

    @classmethod
    def from_toml(cls, path: str | Path) -> RobotModel:
        """A robot from a TOML file (see ``data/reference_robot.toml`` for the schema)."""
        return cls.from_dict(schema.load_toml(path, "robot config"), source=str(path))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "robot config") -> RobotModel:
        """A robot from parsed TOML data; unknown keys and bad values are rejected by name."""
        schema.check_keys(data, source, ("robot", "segment"), ("estimator",))
        robot = data["robot"]
        where = f"{source} [robot]"
        schema.check_keys(robot, where, _ROBOT_KEYS, _ROBOT_OPT)
        radius = schema.number(
            robot,
            "pitch_radius_m",
            where,
            lo=1e-5,
            hi=0.5,
            lo_open=True,
            hint="lengths are in metres",
        )
        gravity = schema.vector(robot, "gravity_m_s2", where, 3, (0.0, 0.0, -9.81))
        use_corr = schema.boolean(robot, "use_corrections", where, False)
        name = schema.string(robot, "name", where, "robot")
        est = data.get("estimator", {})
        ewhere = f"{source} [estimator]"
        schema.check_keys(est, ewhere, (), _EST_OPT)
        max_cond = schema.number(est, "max_condition", ewhere, default=1e7, lo=1.0, hi=1e15)
        tau_err = schema.number(est, "tau_error_n", ewhere, default=4.903325e-3, lo=0.0, hi=1e3)
        segs = data["segment"]
        if not isinstance(segs, list) or not segs:
            raise BadValueError(f"{source}: [[segment]] must be a non-empty array of tables")
        if len(segs) > MAX_SEGMENTS:
            raise BadValueError(
                f"{source}: [[segment]] has {len(segs)} tables; a robot has at most "
                f"{MAX_SEGMENTS} segments (the rig's protocol and the service's cap)"
            )
        segments = tuple(
            Segment.from_table(t, f"{source} [[segment]] #{i + 1}") for i, t in enumerate(segs)
        )
        return cls(segments, radius, gravity, use_corr, max_cond, tau_err, name)  # type: ignore[arg-type]

    def with_corrections(self, kappa: Any, theta_c_rad: Any) -> RobotModel:
        """A corrected copy with new per-segment kappa_t and theta_tc (calibration data)."""
        k = as_array(kappa, "kappa", self.n_segments).reshape(-1)
        tc = as_array(theta_c_rad, "theta_c_rad", self.n_segments).reshape(-1)
        segs = tuple(
            replace(s, kappa=float(a), theta_c_rad=float(b))
            for s, a, b in zip(self.segments, k, tc, strict=True)
        )
        return replace(self, segments=segs, corrected=True)

    def digest(self) -> str:
        """A short hex digest of the robot's physical parameters (what a calibration is for).

        SHA-256 (first 16 hex digits) of a canonical text of the pitch radius, gravity and,
        per segment, length, diameters, Young's modulus, mass per length and bend limit,
        each rounded to 9 significant digits: stable across runs and platforms, changed by
        any parameter. Not included: the kinematic corrections kappa_t, theta_tc (eqs.
        25-26; a calibration fits them), whether they are used, the name and the estimator
        settings, so a model and its corrected copies share a digest.
        """
        import hashlib

        def num(x: float) -> str:
            v = float(x)
            return "0" if v == 0.0 else f"{v:.9g}"

        parts = [f"pitch_radius_m={num(self.pitch_radius_m)}"]
        parts.append("gravity_m_s2=" + ",".join(num(g) for g in self.gravity_m_s2))
        for i, s in enumerate(self.segments):
            fields = (
                s.length_m,
                s.outer_diameter_m,
                s.inner_diameter_m,
                s.youngs_modulus_pa,
                s.mass_per_length_kg_m,
                s.bend_limit_rad,
            )
            parts.append(f"segment{i + 1}=" + ",".join(num(v) for v in fields))
        text = "continuum-wrench robot v1;" + ";".join(parts)
        return hashlib.sha256(text.encode("ascii")).hexdigest()[:16]

    # ------------------------------------------------------------------ basics
    @property
    def n_segments(self) -> int:
        """Number of segments n."""
        return len(self.segments)

    @property
    def n_joints(self) -> int:
        """3n actuators / backbone forces."""
        return 3 * len(self.segments)

    @property
    def length_scale_m(self) -> float:
        """Total length, used to make the estimator's condition number dimensionless."""
        return float(np.sum(self._params.length))

    @property
    def params(self) -> Params:
        """The per-segment constants as arrays (read-only use)."""
        return self._params

    def check_psi(self, psi: Any) -> Array:
        """psi as an array (..., 2n): finite, within each segment's bend limit."""
        arr = as_array(psi, "psi", 2 * self.n_segments)
        theta = arr[..., 0::2]
        bad = (theta < self._lower - 1e-12) | (theta > self._upper + 1e-12)
        if np.any(bad):
            idx = np.argwhere(bad)[0]
            t = int(idx[-1])
            val = float(theta[tuple(idx)])
            raise OutOfRangeError(
                f"segment {t + 1}: theta_{t + 1}L = {math.degrees(val):.3f} deg is a bend of "
                f"{math.degrees(THETA_0 - val):.3f} deg, outside the bend limit of "
                f"{math.degrees(self.segments[t].bend_limit_rad):.3f} deg"
            )
        return arr

    def _kinematics(self, psi: Array) -> tuple[Array, Array, _kin.Stack]:
        theta, delta = _kin.split(psi)
        return theta, delta, _kin.stack(theta, delta, self._params.length)

    # ------------------------------------------------------------------ kinematics
    def joint_values(self, psi: Any) -> Array:
        """Coupled actuator displacements q (..., 3n), eqs. (2)/(10) (eq. 25 when corrected)."""
        p = self.check_psi(psi)
        theta, delta = _kin.split(p)
        return _kin.joint_values(theta, delta, self._params)

    def configuration(self, q: Any) -> Array:
        """psi (..., 2n) from actuator displacements q (..., 3n): inverse of joint_values.

        Per segment, the local q_t = q_t - q_{t-1} is fitted in least squares over the
        redundancy (the common mode sum_i q_ti carries no configuration information).
        delta_t is 0 for a straight (or dead-band) segment; delta is wrapped to (-pi, pi].
        """
        arr = as_array(q, "q", self.n_joints)
        if arr.ndim == 1:  # one configuration: the same kernel on Python floats
            return np.array(_fast.configuration_one(self, self._fast_consts, arr.tolist()))
        p = self._params
        n = self.n_segments
        coupled = arr.reshape(*arr.shape[:-1], n, 3)
        local = np.diff(coupled, axis=-2, prepend=np.zeros_like(coupled[..., :1, :]))
        phi_eff, delta = _k.local_bend(local[..., 0], local[..., 1], local[..., 2], p.radius)
        phi = -_kin.inverse_effective_bend(-phi_eff, p.kappa, p.theta_c, p.smooth)
        psi = np.empty((*arr.shape[:-1], 2 * n))
        psi[..., 0::2] = THETA_0 - phi
        psi[..., 1::2] = delta
        return self.check_psi(psi)

    def tip_pose(self, psi: Any) -> tuple[Array, Array]:
        """Rotation (..., 3, 3) and position (..., 3) of segment n's end disk in {b1}."""
        _, _, frames = self._kinematics(self.check_psi(psi))
        return frames.tip_rot, frames.tip_pos

    def disk_frames(self, psi: Any) -> tuple[Array, Array]:
        """End-disk rotations (..., n, 3, 3) and positions (..., n, 3) of every segment in {b1}."""
        _, _, frames = self._kinematics(self.check_psi(psi))
        rots = np.concatenate([frames.base_rot[..., 1:, :, :], frames.tip_rot[..., None, :, :]], -3)
        return rots, frames.end_pos

    def backbone_curve(self, psi: Any, points_per_segment: int = 20) -> Array:
        """Primary backbone centre line (..., n * points + 1, 3) in {b1}, base to tip."""
        p = self.check_psi(psi)
        theta, delta, frames = self._kinematics(p)
        s = np.linspace(0.0, 1.0, points_per_segment + 1)[1:]
        eps = theta - THETA_0  # (..., n)
        # point at arc fraction s: same formulas with eps -> s eps, L -> s L
        es = eps[..., None] * s  # (..., n, k)
        _, b, _, s0 = _kin.coeff_abc(es)
        length = self._params.length[:, None] * s
        cd, sd = np.cos(delta)[..., None], np.sin(delta)[..., None]
        local = np.stack([length * cd * b, -length * sd * b, length * s0], axis=-1)
        pts = frames.base_pos[..., None, :] + np.einsum(
            "...nij,...nkj->...nki", frames.base_rot, local
        )
        lead = p.shape[:-1]
        pts = pts.reshape(*lead, -1, 3)
        return np.concatenate([np.zeros((*lead, 1, 3)), pts], axis=-2)

    def jacobian_x(self, psi: Any) -> Array:
        """J_nx (..., 6, 2n): tip twist [v; w] in {b1} per psi rate, eqs. (6)/(8)."""
        _, _, frames = self._kinematics(self.check_psi(psi))
        return frames.jx

    def jacobian_q(self, psi: Any) -> Array:
        """J_nq (..., 3n, 2n): coupled joint-space Jacobian, eq. (10) (eq. 26 when corrected)."""
        theta, delta = _kin.split(self.check_psi(psi))
        return _kin.jacobian_q(theta, delta, self._params)

    # ------------------------------------------------------------------ energy
    def energy(self, psi: Any) -> Array:
        """Potential energy (...): elastic, eq. (14), plus gravity when mass_per_length > 0."""
        theta, delta, frames = self._kinematics(self.check_psi(psi))
        e = _energy.elastic_energy(theta, delta, self._params)
        if np.any(self._params.mass):
            e = e + _energy.gravity_energy(theta, delta, self._params, frames)
        return e

    def energy_gradient(self, psi: Any) -> Array:
        """Analytic dE/dpsi (..., 2n) of :meth:`energy`."""
        theta, delta, frames = self._kinematics(self.check_psi(psi))
        return self._gradient(theta, delta, frames)

    def _gradient(self, theta: Array, delta: Array, frames: _kin.Stack) -> Array:
        d_th, d_de = _energy.elastic_gradient(theta, delta, self._params)
        if np.any(self._params.mass):
            g_th, g_de = _energy.gravity_gradient(theta, delta, self._params, frames)
            d_th, d_de = d_th + g_th, d_de + g_de
        out = np.empty((*theta.shape[:-1], 2 * theta.shape[-1]))
        out[..., 0::2] = d_th
        out[..., 1::2] = d_de
        return out

    # ------------------------------------------------------------------ statics
    def statics_terms(self, psi: Any) -> dict[str, Array]:
        """Everything eq. (13) needs at psi, from one kinematics pass.

        Returns ``jx`` (..., 6, 2n), ``jq`` (..., 3n, 2n), ``grad`` (..., 2n) and the tip pose
        ``tip_rot`` (..., 3, 3), ``tip_pos`` (..., 3).
        """
        p = self.check_psi(psi)
        theta, delta, frames = self._kinematics(p)
        return {
            "jx": frames.jx,
            "jq": _kin.jacobian_q(theta, delta, self._params),
            "grad": self._gradient(theta, delta, frames),
            "tip_rot": frames.tip_rot,
            "tip_pos": frames.tip_pos,
        }

    def backbone_forces(self, psi: Any, wrench: Any, preload: Any = None) -> Array:
        """Forward statics, eq. (13): backbone forces tau (..., 3n) that hold ``wrench``.

        ``wrench`` (..., 6) is applied by the environment on the robot. The minimum-norm
        solution of J_nq^T tau = grad E - J_nx^T W is returned, plus an optional per-segment
        common-mode ``preload`` (..., n) in N (positive = compression) which lies in the null
        space of J_nq^T and so holds no wrench.
        """
        p = self.check_psi(psi)
        w = as_array(wrench, "wrench", 6)
        p, w = broadcast_lead("psi", p, "wrench", w)
        return self.forces_from_terms(self.statics_terms(p), w, preload)

    def forces_from_terms(
        self, terms: Mapping[str, Array], wrench: Array, preload: Any = None
    ) -> Array:
        """Eq. (13) solved for tau with precomputed :meth:`statics_terms`."""
        rhs = terms["grad"] - np.einsum("...ji,...j->...i", terms["jx"], wrench)
        pinv = np.linalg.pinv(np.swapaxes(terms["jq"], -1, -2))
        tau = np.einsum("...ij,...j->...i", pinv, rhs)
        if preload is not None:
            pre = as_array(preload, "preload", self.n_segments)
            tau = tau + np.repeat(pre, 3, axis=-1)
        return tau

    def positions_statics(self, q: Any) -> _fast.Forward:
        """psi and eq. (13)'s terms at one set of actuator positions q (3n,), on Python
        floats: :meth:`configuration`, :meth:`joint_values` and :meth:`statics_terms` in one
        pass (equal within rounding), for a simulated plant's re-solve at 200 Hz. The
        result's ``residual`` is q - joint_values(psi) (each segment's common mode)."""
        arr = as_array(q, "q", self.n_joints)
        if arr.ndim != 1:
            raise ShapeError(f"q must have shape ({self.n_joints},), got {arr.shape}")
        return _fast.forward_one(self, self._fast_consts, arr.tolist())

    def forces_from_positions_statics(self, terms: _fast.Forward, wrench: Any) -> Array:
        """Eq. (13) solved for tau (3n,) with :meth:`positions_statics`' terms: the
        minimum-norm tau holding ``wrench`` (6,), as :meth:`forces_from_terms`."""
        w = as_array(wrench, "wrench", 6)
        if w.ndim != 1:
            raise ShapeError(f"wrench must have shape (6,), got {w.shape}")
        return np.array(_fast.forces_one(self._fast_consts, terms, w.tolist()))

    def estimate_wrench(
        self, psi: Any, tau: Any, prior: Any = None, tau_error_n: Any = None
    ) -> _statics.EstimateResult:
        """Estimate the external tip wrench from backbone forces, eqs. (16)/(17).

        Args:
            psi: configuration (..., 2n) in rad.
            tau: measured backbone forces (..., 3n) in N, positive in compression.
            prior: wrench eta (..., 6) for the unobservable directions (eq. 16); default 0.
            tau_error_n: per-channel load-cell error in N for the eq. (22) bounds
                (default: the model's ``tau_error_n``).
        """
        if tau_error_n is not None:
            _check_tau_error(tau_error_n)
        one = self._estimate_one(psi, tau, prior, tau_error_n)
        if one is not None:
            return one
        p, t, eta, err = self._estimate_inputs(psi, tau, prior, tau_error_n)
        if p.ndim == 1 and t.ndim == 1 and (eta is None or eta.ndim == 1):
            return _squeeze(self._estimate(p[None], t[None], eta, err))
        return self._estimate(p, t, eta, err)

    def estimate_wrench_batch(
        self, psi: Any, tau: Any, prior: Any = None, tau_error_n: Any = None
    ) -> _statics.EstimateResult:
        """:meth:`estimate_wrench` with the batch axis kept (shapes (N, ...))."""
        if tau_error_n is not None:
            _check_tau_error(tau_error_n)
        p, t, eta, err = self._estimate_inputs(psi, tau, prior, tau_error_n)
        return self._estimate(np.atleast_2d(p), np.atleast_2d(t), eta, err)

    def _estimate_inputs(
        self, psi: Any, tau: Any, prior: Any, tau_error_n: Any
    ) -> tuple[Array, Array, Array | None, Any]:
        p = self.check_psi(psi)
        t = as_array(tau, "tau", self.n_joints)
        eta = None if prior is None else as_array(prior, "prior", 6)
        err = self.tau_error_n if tau_error_n is None else as_array(tau_error_n, "tau_error_n")
        return p, t, eta, err

    def _estimate_one(
        self, psi: Any, tau: Any, prior: Any, tau_error_n: Any
    ) -> _statics.EstimateResult | None:
        """The private speed strategy: one well-conditioned configuration of a 3-segment,
        gravity-free robot given as flat float sequences, assembled and solved on Python
        floats (eq. 17 through one LU factorisation). None when it does not apply; the
        caller then takes the general path, which gives the same result."""
        k = self._fast_consts
        if not (
            k.single_ok and prior is None and (tau_error_n is None or type(tau_error_n) is float)
        ):
            return None
        ps, ts = _fast_lists(psi, tau)
        if ps is None or ts is None or len(ps) != 6 or len(ts) != 9:
            return None
        _fast.check_one(self, k, ps, ts)
        solved = _fast.solve_one(k, ps, ts)
        if solved is None:
            return None
        w, cond, inv, src = solved
        err = self.tau_error_n if tau_error_n is None else tau_error_n
        return _statics.EstimateResult(
            w, np.True_, cond, None, err, partial(_fast.sensitivity_one, k, inv, src)
        )

    def _estimate(self, p: Array, t: Array, eta: Array | None, err: Any) -> _statics.EstimateResult:
        """Eqs. (16)/(17) over a batch (..., 2n), (..., 3n): the one general path."""
        p, t = broadcast_lead("psi", p, "tau", t)
        lead = p.shape[:-1]
        p2 = p.reshape(-1, p.shape[-1])
        t2 = t.reshape(-1, t.shape[-1])
        if eta is not None:
            eta = np.broadcast_to(eta, (*lead, 6)).reshape(-1, 6)
        a, rhs, neg_jqt = self._system(p2, t2)
        w, valid, cond, g = _statics.solve_system(
            a, rhs, eta, self.length_scale_m, self.max_condition
        )
        return _statics.EstimateResult(
            w.reshape(*lead, 6),
            valid.reshape(lead),
            cond.reshape(lead),
            None,
            np.asarray(err, float),
            partial(
                _product, g.reshape(*lead, 6, g.shape[-1]), _reshaped(neg_jqt, lead, self.n_joints)
            ),
        )

    def _system(self, p: Array, t: Array) -> tuple[Array, Array, Any]:
        """A (N, 6, 2n), rhs (N, 2n) and a maker of -J_nq^T (N, 2n, 3n) for flat batches: the
        kernel's assembly for a gravity-free robot, else the matrix form (gravity)."""
        k = self._fast_consts
        if not k.gravity_off:
            a, rhs, njqt = self.estimation_system(p, t)
            return a, rhs, partial(_identity, njqt)
        if p.shape[0] == 1:  # one configuration: the assembly on floats is the cheaper
            a, rhs, src1 = _fast.assemble_single(k, p[0], t[0])
            return a, rhs, partial(_fast.nq_single, k, src1)
        a, rhs, src = _fast.assemble_batch(k, p, t)
        return a, rhs, partial(_fast.nq_batch, k, src)

    def estimation_system(self, psi: Any, tau: Any) -> tuple[Array, Array, Array]:
        """A = [J_nv / l; J_nw] (..., 6, 2n), rhs = grad E - J_nq^T tau (..., 2n) and -J_nq^T
        (..., 2n, 3n) from the matrix-form Jacobians (eqs. 8, 10, 14): the reference that
        the fast assembly is tested against, and the gravity-on path."""
        p = self.check_psi(psi)
        t = as_array(tau, "tau", self.n_joints)
        p, t = broadcast_lead("psi", p, "tau", t)
        terms = self.statics_terms(p)
        return _statics.matrix_system(
            terms["jx"], terms["jq"], terms["grad"], t, self.length_scale_m
        )

    # ------------------------------------------------------------------ index
    def performance_index(self, psi: Any, length_unit: float = 1.0) -> Array:
        """chi = ||(J_nx^T)^+ J_nq^T||_F, eq. (23), with lengths in ``length_unit`` metres.

        Smaller is better: it bounds how load-cell errors reach the wrench (eq. 22). The
        value depends on the unit (MODEL.md); 1e-3 reproduces the paper's Fig. 4 study.
        """
        return self.index_details(psi, length_unit)["chi"]

    def index_details(self, psi: Any, length_unit: float = 1.0) -> dict[str, Array]:
        """chi (eq. 23) with its parts: force/moment row norms and the condition number."""
        if not (
            isinstance(length_unit, int | float) and math.isfinite(length_unit) and length_unit > 0
        ):
            raise InputError(
                f"length_unit must be a positive number of metres, got {length_unit!r}"
            )
        p = self.check_psi(psi)
        theta, delta, frames = self._kinematics(p)
        jx = frames.jx
        jq = _kin.jacobian_q(theta, delta, self._params)
        k, cond = _statics.sensitivity_in_unit(jx, jq, float(length_unit))
        force = np.sqrt(np.sum(k[..., :3, :] ** 2, axis=(-1, -2)))
        moment = np.sqrt(np.sum(k[..., 3:, :] ** 2, axis=(-1, -2)))
        return {
            "chi": np.sqrt(force**2 + moment**2),
            "force_norm": force,
            "moment_norm": moment,
            "condition": cond,
        }


def _fast_lists(psi: Any, tau: Any) -> tuple[list[float] | None, list[float] | None]:
    """psi and tau as lists of floats when both are flat float sequences, else (None, None)."""
    if isinstance(psi, np.ndarray) and isinstance(tau, np.ndarray):
        if psi.ndim == 1 and tau.ndim == 1 and psi.dtype.kind == "f" and tau.dtype.kind == "f":
            return psi.tolist(), tau.tolist()
        return None, None
    if isinstance(psi, list | tuple) and isinstance(tau, list | tuple):
        if all(type(x) is float for x in psi) and all(type(x) is float for x in tau):
            return list(psi), list(tau)
    return None, None


def _squeeze(res: _statics.EstimateResult) -> _statics.EstimateResult:
    """Drop the batch axis of length 1 of a vectorised result."""
    return _statics.EstimateResult(
        res.wrench[0], res.valid[0], res.condition[0], res.sensitivity[0], res.tau_error_n
    )


def _identity(x: Array) -> Array:
    return x


def _product(g: Array, make: Any) -> Array:
    """The sensitivity G (-J_nq^T) on first access (EstimateResult's lazy part)."""
    return np.matmul(g, make())


class _reshaped:
    """-J_nq^T source that reshapes a flat batch back to the caller's batch shape."""

    def __init__(self, make: Any, lead: tuple[int, ...], n_joints: int) -> None:
        self.make, self.lead, self.n_joints = make, lead, n_joints

    def __call__(self) -> Array:
        m = self.make()
        return m.reshape(*self.lead, m.shape[-2], self.n_joints)


def _check_tau_error(value: Any) -> None:
    """A per-channel load-cell error must be finite and non-negative (N)."""
    arr = as_array(value, "tau_error_n")
    if np.any(arr < 0.0):
        raise OutOfRangeError(f"tau_error_n must be >= 0 N, got {arr.tolist()}")
