"""The per-sample estimate: one pure function shared by the live loop and replay.

    counts --(calibration)--> forces --+
    actuator positions --(eq. 10^-1)--> psi --+--> estimate_wrench (eqs. 16/17, 22)

Same inputs, same bits: replay calls exactly this with the recorded counts and positions.
The estimate agrees with ``RobotModel.estimate_wrench`` to rounding (a test).

The per-sample product W = W_0 + S tau is one kernel, :func:`wrench_block`, for a block of
samples: the live loop calls it with a block of one, replay with blocks of thousands
(:meth:`Estimator.estimate_block`). Its result for a sample does not depend on the block:
each entry is the same sequence of IEEE operations (products, then a left-to-right
running sum over the 3n columns, then W_0), with no BLAS whose summation order may change
with the shapes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import InputError, OutOfRangeError
from continuum_wrench.logging.topics import EstimateQuality, RobotConfiguration, WrenchEstimate

__all__ = [
    "ESTIMATORS",
    "BlockEstimate",
    "CycleEstimate",
    "Estimator",
    "TwistEstimator",
    "estimate_records",
    "make_estimator",
    "wrench_block",
]

#: the estimators a run can use: the paper's (eqs. 16/17, the default) and the twist-aware
#: one (estimation.twist)
ESTIMATORS = ("paper", "twist")

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CycleEstimate:
    """What one sample yields (SI; wrench on the robot in {b1})."""

    psi: Array  # (2n,)
    force_n: Array  # (3,)
    torque_nm: Array  # (3,)
    valid: bool
    condition: float
    force_bound_n: float
    moment_bound_nm: float
    chi: float
    configuration_ok: bool  # False when the positions map outside the bend limits


def wrench_block(w0: Array, sens_t: Array, tau: Array, terms: Array | None = None) -> Array:
    """W = W_0 + S tau (eqs. 16/17 linear in tau) for a block of m samples: ``w0`` (m, 6),
    ``sens_t`` = S transposed (m, 3n, 6), ``tau`` (m, 3n) -> (m, 6); one sample without the
    block axis (``w0`` (6,), ``sens_t`` (3n, 6), ``tau`` (3n,) -> (6,)), the same operations.

    Entry (k, i) is ``((W_0[k,i] + S[k,i,0] tau[k,0]) + S[k,i,1] tau[k,1]) + ...``: W_0 and
    the products in rows of ``terms`` (m, 3n + 1, 6), their running sum down the rows
    (``add.accumulate``, a sequential scan by definition), each an elementwise IEEE
    operation. So a sample's result is the same bits in a block of one (the live loop) and
    in a block of many (replay), whatever the BLAS. ``terms``: a buffer of that shape whose
    first row already holds W_0 (the live estimator keeps one per configuration).
    """
    if terms is None:
        terms = np.empty((*sens_t.shape[:-2], sens_t.shape[-2] + 1, sens_t.shape[-1]))
        terms[..., 0, :] = w0
    out: Array
    if sens_t.ndim == 2:  # one sample (the live loop): plain indexes, the same operations
        np.multiply(sens_t, tau[:, None], out=terms[1:])
        out = np.add.accumulate(terms, axis=0)[-1]
    else:
        np.multiply(sens_t, tau[:, :, None], out=terms[:, 1:])
        out = np.add.accumulate(terms, axis=1)[:, -1]
    return out


@dataclass(frozen=True, slots=True)
class BlockEstimate:
    """What a block of m samples yields (:meth:`Estimator.estimate_block`): the wrench of
    each sample and, per sample, the index of its configuration in ``configs``."""

    force_n: Array  # (m, 3)
    torque_nm: Array  # (m, 3)
    config_index: NDArray[np.intp]  # (m,)
    #: per distinct configuration: (psi, valid, condition, force_bound_n, moment_bound_nm,
    #: chi, configuration_ok), as :class:`CycleEstimate` carries them
    configs: list[tuple[Array, bool, float, float, float, float, bool]]


def estimate_records(
    est: CycleEstimate, configuration_names: list[str]
) -> tuple[RobotConfiguration, WrenchEstimate, EstimateQuality]:
    """The records one estimate publishes (live loop and replay alike), in publishing
    order; each on its class's topic (``record.topic``)."""
    return (
        RobotConfiguration(configuration_names, est.psi),
        WrenchEstimate(est.force_n, est.torque_nm),
        EstimateQuality(est.valid, est.condition, est.force_bound_n, est.moment_bound_nm, est.chi),
    )


class Estimator:
    """``(positions_m, forces_n) -> CycleEstimate`` for one robot model.

    Eqs. (16)/(17) are linear in tau for a fixed configuration: W = W_0(psi) + S(psi) tau,
    with S = dW/dtau = -(J_nx^T)^+ J_nq^T and W_0 the estimate for tau = 0. Everything that
    depends on psi (W_0, S, validity, condition, the eq. (22) bounds, chi) is computed once
    per distinct set of actuator positions, and each sample costs one 6 x 3n product
    (:func:`wrench_block`). The result is the same function of (positions, forces)
    whatever the order of the samples and however they are blocked
    (:meth:`estimate_block`), so replay reproduces the live estimate bit for bit.
    """

    def __init__(self, model: Any) -> None:
        from dataclasses import replace

        self.model = model
        # the same robot without bend limits, to map out-of-limit positions (then clipped)
        self._loose = replace(
            model, segments=tuple(replace(s, bend_limit_rad=math.inf) for s in model.segments)
        )
        self._limits = np.array([s.bend_limit_rad for s in model.segments])
        self._key: bytes | None = None
        self._cached: tuple[Array, Array, Array, bool, float, float, float, float, bool] | None
        self._cached = None
        self._terms = np.empty((model.n_joints + 1, 6))

    def _prepare(self, positions_m: Array) -> None:
        try:
            psi = self.model.configuration(positions_m)
            ok = True
        except OutOfRangeError:  # bend outside the limits: report, estimate at the limit
            psi = self._loose.configuration(positions_m)
            lim = self._limits
            psi[0::2] = np.clip(psi[0::2], np.pi / 2 - lim, np.pi / 2 + lim)
            ok = False
        res = self.model.estimate_wrench(psi, np.zeros(self.model.n_joints))
        fb, mb = res.error_bound()
        # eq. (23) in SI is the Frobenius norm of the estimator's own dW/dtau (equal to
        # performance_index(psi) whenever eq. 17 applies; no second kinematics pass)
        chi = float(np.linalg.norm(res.sensitivity))
        w0 = np.asarray(res.wrench, dtype=np.float64).copy()
        sens_t = np.ascontiguousarray(np.asarray(res.sensitivity, dtype=np.float64).T)
        self._terms = np.empty((sens_t.shape[0] + 1, 6))  # wrench_block's, W_0 first
        self._terms[0] = w0
        self._cached = (
            psi,
            w0,
            sens_t,
            bool(res.valid) and ok,
            float(res.condition),
            float(fb),
            float(mb),
            chi,
            ok,
        )

    def __call__(self, positions_m: Array, forces_n: Array) -> CycleEstimate:
        q = np.asarray(positions_m, dtype=np.float64)
        key = q.tobytes()
        if key != self._key or self._cached is None:
            self._prepare(q)
            self._key = key
        psi, w0, sens, valid, cond, fb, mb, chi, ok = self._cached  # type: ignore[misc]
        tau = np.asarray(forces_n, dtype=np.float64)
        # tau . tau is inf or nan exactly when some entry is (forces are far below 1e150 N)
        if tau.shape != (sens.shape[0],) or not math.isfinite(tau.dot(tau)):
            raise InputError(f"forces_n must be {sens.shape[0]} finite values, got {tau!r}")
        w = wrench_block(w0, sens, tau, self._terms)
        return CycleEstimate(psi, w[:3], w[3:], valid, cond, fb, mb, chi, ok)

    def estimate_block(self, positions_m: Array, forces_n: Array) -> BlockEstimate:
        """The estimates of m samples at once, ``positions_m`` and ``forces_n`` (m, 3n):
        bit for bit what m calls of this estimator give (:func:`wrench_block`). What
        depends on the configuration is computed once per run of equal positions."""
        q = np.ascontiguousarray(positions_m, dtype=np.float64)
        tau = np.ascontiguousarray(forces_n, dtype=np.float64)
        m = len(q)
        nj = self.model.n_joints
        if tau.shape != (m, nj) or q.shape != (m, nj):
            raise InputError(
                f"positions_m and forces_n must be ({m}, {nj}), got {q.shape} and {tau.shape}"
            )
        finite = np.isfinite(tau).all(axis=1)
        if not finite.all():
            bad = int(np.argmin(finite))
            raise InputError(f"forces_n must be {nj} finite values, got {tau[bad]!r}")
        # runs of equal positions (as bytes, as the per-sample cache compares them)
        if m:
            bits = q.view(np.uint64)  # the per-sample cache keys on the bytes
            change = np.empty(m, dtype=bool)
            change[0] = True
            np.any(bits[1:] != bits[:-1], axis=1, out=change[1:])
            starts = np.flatnonzero(change)
        else:
            starts = np.zeros(0, dtype=np.intp)
        configs: list[tuple[Array, bool, float, float, float, float, bool]] = []
        w0s = np.empty((len(starts), 6))
        senss = np.empty((len(starts), nj, 6))  # S transposed, as wrench_block takes it
        for k, i in enumerate(starts.tolist()):
            row = q[i]
            key = row.tobytes()
            if key != self._key or self._cached is None:
                self._prepare(row)
                self._key = key
            psi, w0, sens, valid, cond, fb, mb, chi, ok = self._cached  # type: ignore[misc]
            configs.append((psi, valid, cond, fb, mb, chi, ok))
            w0s[k] = w0
            senss[k] = sens
        index = np.cumsum(change) - 1 if m else np.zeros(0, dtype=np.intp)
        index = index.astype(np.intp, copy=False)
        w = wrench_block(w0s[index], senss[index], tau)
        return BlockEstimate(w[:, :3], w[:, 3:], index, configs)


class TwistEstimator:
    """``(positions_m, forces_n) -> CycleEstimate`` with the twist-aware estimator
    (``estimation.twist.TwistModel``): the wrench with the deflected shape, a fixed number of
    Newton iterations from the paper's estimate (and from no load where those do not
    converge), so that it is one function of (positions, forces) and replay reproduces it
    bit for bit. ``stiffness``: the ``[twist]`` table of the
    calibration (None: the design values); its ``std`` gives the bound's model term (eq. 22
    plus the stiffness uncertainty). ``psi`` is the actuator positions' configuration (eq.
    10^-1), as the paper estimator reports it.
    """

    def __init__(self, model: Any, stiffness: Any = None) -> None:
        from dataclasses import replace

        from continuum_wrench.estimation.twist import TwistModel, TwistStiffness

        self.model = model
        st = None
        self._std: Array | None = None
        if stiffness is not None:
            st = TwistStiffness.of_table(stiffness)
            if stiffness.std:
                self._std = np.asarray(stiffness.std, dtype=np.float64)
        self.twist = TwistModel(model, st)
        self._loose = replace(
            model, segments=tuple(replace(s, bend_limit_rad=math.inf) for s in model.segments)
        )
        self._limits = np.array([s.bend_limit_rad for s in model.segments])
        self._n = model.n_joints
        #: the positions' bytes and their (psi, within the limits): the actuators hold
        #: still for most samples, as the paper estimator's cache has it
        self._key: bytes | None = None
        self._config: tuple[Array, bool] = (np.zeros(2 * model.n_segments), True)

    def __call__(self, positions_m: Array, forces_n: Array) -> CycleEstimate:
        q = np.asarray(positions_m, dtype=np.float64)
        tau = np.asarray(forces_n, dtype=np.float64)
        if tau.shape != (self._n,) or not math.isfinite(tau.dot(tau)):
            raise InputError(f"forces_n must be {self._n} finite values, got {tau!r}")
        key = q.tobytes()
        if key != self._key:
            psi = self._loose.configuration(q)
            bend = np.abs(psi[0::2] - np.pi / 2)
            ok = bool(np.all(bend <= self._limits + 1e-12))
            if not ok:
                psi[0::2] = np.clip(psi[0::2], np.pi / 2 - self._limits, np.pi / 2 + self._limits)
            self._config, self._key = (psi, ok), key
        psi, ok = self._config
        res = self.twist.estimate(q, tau)
        fb, mb = res.error_bound(self.model.tau_error_n, self._std)
        w = res.wrench
        return CycleEstimate(
            psi,
            w[:3].copy(),
            w[3:].copy(),
            bool(res.valid) and ok,
            float(res.condition),
            float(fb),
            float(mb),
            float(np.linalg.norm(res.sensitivity)),
            ok,
        )


def make_estimator(model: Any, estimator: str = "paper", calibration: Any = None) -> Any:
    """The per-sample estimator a run uses: ``paper`` (:class:`Estimator`, eqs. 16/17) or
    ``twist`` (:class:`TwistEstimator`, with the calibration's ``[twist]`` stiffness)."""
    if estimator == "paper":
        return Estimator(model)
    if estimator == "twist":
        return TwistEstimator(model, getattr(calibration, "twist", None))
    raise InputError(f"unknown estimator {estimator!r}; choose from {', '.join(ESTIMATORS)}")
