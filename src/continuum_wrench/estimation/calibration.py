"""Calibration fitting on bench data: kinematic corrections and load-cell gain / offset (pure).

The paper corrects the kinematics with kappa_t and theta_tc per segment (eqs. 25-26, as
read in MODEL.md) fitted to experiments; this module fits them, and per-channel load-cell
gain and offset errors, or any subset, by nonlinear least squares
(``scipy.optimize.least_squares``) on calibration-weight data (Experiment I).

Each :class:`BenchSample` is one known load: the mean actuator positions q and raw ADC
counts over a no-load (tare) window and over the loaded window at the same configuration,
and the applied wrench W_a (SI, {b1}, about the end-disk centre). For parameters x:

    forces  tau(c) = (c - o_i) g_i,  g_i = g0_i (1 + dg_i),  o_i = o0_i + do_i
    psi     = model_x.configuration(q)            (inverse of eq. 25 with kappa_t, theta_tc)
    W(q, c) = eqs. (16)/(17) of model_x at psi with tau(c)

Residuals (in grams-force and mN m, the paper's units, so both kinds weigh alike):
tared, W(q_load, c_load) - W(q_tare, c_tare) - W_a, in which load-cell offsets cancel; with
``offset`` in the fitted set, absolute: W(q_load, c_load) - W_a and W(q_tare, c_tare) - 0
(offsets are then observable, but only as far as the model explains the unloaded forces:
gravity and preload it does not model bias them).

Regularised (maximum a posteriori): bench data from a few configurations do not identify
every parameter (load-cell gains trade against kappa_t; unregularised, the fit sends gains to
their bounds and makes held-out configurations worse), so each parameter has a Gaussian prior
about its nominal value (:data:`DEFAULT_PRIOR_STD`), added as residuals
``sigma_d (x - x0) / sigma_p`` beside the data residuals, with ``sigma_d`` the data's error
floor (:data:`DEFAULT_DATA_STD`). The data Jacobian scaled by the priors and by ``sigma_d``
has ``rank`` singular values >= :data:`IDENTIFIABLE_SV`: the directions the data identify;
the prior holds the others.

Uncertainties: the posterior covariance s^2 (J_d^T J_d + sigma_d^2 diag(1 / sigma_p^2))^-1 at
the solution, s^2 = max(SSR_d / (m - p), sigma_d^2) (the residual variance, not below the
floor), standard deviations its diagonal's square roots, correlations from it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import EstimationError, InputError, ShapeError

Array = NDArray[np.float64]

__all__ = [
    "DEFAULT_DATA_STD",
    "DEFAULT_PRIOR_STD",
    "PARAMETER_GROUPS",
    "STIFFNESS_GROUPS",
    "BenchSample",
    "CalibrationFit",
    "fit_calibration",
    "fitted_model",
    "fitted_twist",
    "sensed_wrenches",
]

G0 = 9.80665  # standard gravity (constants.G0; estimation imports nothing but errors)
#: gram-force in newtons and mN m in N m: residual units
_SCALE = np.array([1e3 / G0] * 3 + [1e3] * 3)

#: parameter groups that can be fitted
PARAMETER_GROUPS = ("kappa", "theta_c", "gain", "offset", "ei", "gj", "compliance")
#: the twist estimator's stiffness groups (estimation.twist), fitted as log factors about
#: the start stiffness: only with ``stiffness`` given (the twist estimator)
STIFFNESS_GROUPS = ("ei", "gj", "compliance")


@dataclass(frozen=True)
class BenchSample:
    """One known load at one configuration (means over the tare and load windows)."""

    config: str
    load_g: float
    positions_tare_m: Array  # (3n,)
    counts_tare: Array  # (3n,) mean raw ADC counts
    positions_load_m: Array  # (3n,)
    counts_load: Array  # (3n,)
    applied_wrench: Array  # (6,) N, N m on the robot, {b1}, about the end-disk centre


@dataclass(frozen=True)
class CalibrationFit:
    """Result of :func:`fit_calibration` (SI; theta_c in rad)."""

    kappa: Array  # (n,)
    theta_c_rad: Array  # (n,)
    gain_n_per_count: Array  # (3n,)
    offset_counts: Array  # (3n,)
    correction_shape: str
    fitted: tuple[str, ...]  # the parameter groups fitted
    names: tuple[str, ...]  # one per fitted parameter, e.g. "kappa_1", "gain_4"
    values: Array  # fitted parameter values (kappa; theta_c in rad; gain in N/count; ...)
    std: Array  # one-sigma uncertainties of values
    covariance: Array
    residual_std: float  # s, in the residual units (g and mN m)
    n_residuals: int
    cost: float
    success: bool
    message: str
    fit_configs: tuple[str, ...] = field(default=())
    prior_std: Array = field(default_factory=lambda: np.zeros(0))  # as values; inf: none
    rank: int = 0  # directions the data identify (of len(values))
    condition: float = math.nan  # of the data Jacobian (raw parameter units)
    singular_values: Array = field(default_factory=lambda: np.zeros(0))  # prior-scaled
    at_bound: tuple[str, ...] = ()  # parameters that ended on a bound
    #: the twist estimator's fitted stiffness (None: the paper estimator was fitted)
    stiffness: Any = None
    #: relative (log) std of ei_1..n, gj_1..n, compliance_1..n (the prior's where not fitted)
    stiffness_std: Array = field(default_factory=lambda: np.zeros(0))

    @property
    def correlation(self) -> Array:
        """The parameters' correlation matrix (from :attr:`covariance`)."""
        d = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
        with np.errstate(divide="ignore", invalid="ignore"):
            c = self.covariance / np.outer(d, d)
        return np.where(np.outer(d, d) > 0, c, 0.0)

    def uncertainty(self, name: str) -> float:
        """The one-sigma uncertainty of a fitted parameter by name (e.g. ``kappa_2``)."""
        try:
            return float(self.std[self.names.index(name)])
        except ValueError:
            raise InputError(f"{name!r} was not fitted (fitted: {', '.join(self.names)})") from None


def _stack(samples: Sequence[BenchSample], n_joints: int) -> tuple[Array, ...]:
    if not samples:
        raise InputError("calibration needs at least one bench sample")
    arrs = []
    for name in ("positions_tare_m", "counts_tare", "positions_load_m", "counts_load"):
        a = np.array([np.asarray(getattr(s, name), float) for s in samples])
        if a.shape != (len(samples), n_joints) or not np.all(np.isfinite(a)):
            raise ShapeError(f"bench samples: {name} must be {n_joints} finite values each")
        arrs.append(a)
    w = np.array([np.asarray(s.applied_wrench, float) for s in samples])
    if w.shape != (len(samples), 6) or not np.all(np.isfinite(w)):
        raise ShapeError("bench samples: applied_wrench must be 6 finite values each")
    arrs.append(w)
    return tuple(arrs)


def _estimate(model: Any, q: Array, tau: Array, stiffness: Any = None) -> Array:
    """Wrench estimates (N, 6) at actuator positions q (N, 3n) for forces tau (N, 3n);
    with ``stiffness`` (estimation.twist.TwistStiffness) the twist estimator's."""
    from dataclasses import replace

    if stiffness is not None:
        from continuum_wrench.estimation.twist import TwistModel

        return TwistModel(model, stiffness).estimate_batch(q, tau).wrench

    loose = replace(
        model, segments=tuple(replace(s, bend_limit_rad=math.pi) for s in model.segments)
    )
    psi = loose.configuration(q)
    return np.asarray(loose.estimate_wrench_batch(psi, tau).wrench)


def sensed_wrenches(
    model: Any,
    samples: Sequence[BenchSample],
    gain_n_per_count: Any,
    offset_counts: Any,
    tared: bool = True,
    stiffness: Any = None,
) -> Array:
    """Sensed wrench (N, 6) of each sample with this model and load-cell calibration.

    Tared (the bench's way): load-window estimate minus tare-window estimate; else the
    load-window estimate alone. ``stiffness``: the twist estimator's (None: the paper's).
    """
    n = model.n_joints
    qt, ct, ql, cl, _ = _stack(samples, n)
    g = np.broadcast_to(np.asarray(gain_n_per_count, float), (n,))
    o = np.broadcast_to(np.asarray(offset_counts, float), (n,))
    w_load = _estimate(model, ql, (cl - o) * g, stiffness)
    if not tared:
        return w_load
    return w_load - _estimate(model, qt, (ct - o) * g, stiffness)


#: Prior standard deviations per parameter group, about the nominal values (the start):
#: kappa_t 0.2 and theta_tc 10 deg (wide: Table II's corrections, 1.08-1.13 and 7-13 deg,
#: are within 1 sigma of kappa 1 and 2 sigma of the 1 deg start), load-cell gain 1 %
#: (relative; twice the board's 0.5 % tolerance), offset 20 counts. Measured on three
#: simulated bench runs: held-out (C3) force std 0.10 g with these, 3-4 g without a prior.
DEFAULT_PRIOR_STD: dict[str, float] = {
    "kappa": 0.2,
    "theta_c": math.radians(10.0),
    "gain": 0.01,
    "offset": 20.0,
    "ei": 0.2,
    "gj": 1.0,
    "compliance": 0.5,
}
#: Stiffness priors (twist estimator; relative, as the std of the log factor): EI 20 %
#: (the composite's EI is the design's; the disks and friction change it a little), GJ a
#: factor e (the disk design spans x0.26 .. x5.7 of the composite's G J, docs/cosserat.md),
#: axial compliance a factor 1.6 (the backbones' E A; end fittings add to it)
#: The error floor of bench data that the model cannot explain (friction, noise, the
#: truth's unmodelled mass), in the residual units (g and mN m): it weighs the prior
#: against the data (MAP: data residuals / DATA_STD, prior residuals (x - x0) / prior std).
DEFAULT_DATA_STD = 0.1
#: A singular value of the prior-scaled, noise-scaled Jacobian below this is a direction
#: the data do not identify (a one-prior-sigma step changes the fit by < 1/10 of the floor).
IDENTIFIABLE_SV = 0.1

_BOUNDS = {
    "kappa": (0.5, 2.0),
    "theta_c": (-math.radians(45.0), math.radians(45.0)),
    "gain": (-0.5, 0.5),
    "offset": (-500.0, 500.0),
    "ei": (-1.5, 1.5),
    "gj": (-2.5, 2.5),
    "compliance": (-3.0, 3.0),
}


def _prior_std(groups: Sequence[str], prior_std: Mapping[str, float] | None) -> dict[str, float]:
    out = dict(DEFAULT_PRIOR_STD)
    if prior_std is not None:
        bad = [k for k in prior_std if k not in PARAMETER_GROUPS]
        if bad:
            raise InputError(
                f"prior_std for unknown group(s) {bad}; choose from {', '.join(PARAMETER_GROUPS)}"
            )
        for k, v in prior_std.items():
            v = float(v)
            if not (math.isfinite(v) or v == math.inf) or v < 0:
                raise InputError(f"prior_std[{k!r}] must be >= 0 (inf: no prior), got {v!r}")
            out[k] = v
    for g in groups:
        if out[g] == 0:
            raise InputError(f"prior_std[{g!r}] = 0 fixes the group: leave it out of fit instead")
    return out


def fit_calibration(
    model: Any,
    samples: Sequence[BenchSample],
    gain_n_per_count: Any,
    offset_counts: Any,
    fit: Sequence[str] = ("kappa", "theta_c", "gain"),
    correction_shape: str = "smooth",
    prior_std: Mapping[str, float] | None = None,
    data_std: float = DEFAULT_DATA_STD,
    stiffness: Any = None,
) -> CalibrationFit:
    """Fit the chosen parameter groups (:data:`PARAMETER_GROUPS`) to ``samples``.

    ``model`` gives the start (its own corrections if it is corrected, else kappa = 1 and
    theta_c = 1 deg) and everything not fitted; ``gain_n_per_count`` / ``offset_counts``
    (per channel) are the load-cell calibration the counts were taken with and the start
    of the gain and offset fit. ``correction_shape`` is "smooth" (no dead band; the
    simulated truth robot's) or "dead_band" (MODEL.md's reading of eq. 25).

    Regularised (maximum a posteriori): each parameter has a Gaussian prior about its start
    with the group's std (:data:`DEFAULT_PRIOR_STD`, overridden by ``prior_std``; ``inf``:
    none), weighed against data residuals of std ``data_std`` (g, mN m). A parameter the
    data do not identify stays near its start instead of running to a bound; ``rank`` and
    ``condition`` of the result say how many directions the data alone identify.

    ``stiffness`` (estimation.twist.TwistStiffness): fit for the twist estimator, starting
    from this stiffness; the groups ``ei``, ``gj``, ``compliance`` (per segment, log
    factors about the start) may then be fitted too.
    """
    groups = tuple(dict.fromkeys(fit))
    bad = [g for g in groups if g not in PARAMETER_GROUPS]
    if bad or not groups:
        raise InputError(
            f"unknown parameter group(s) {bad or '(none)'}; choose from "
            f"{', '.join(PARAMETER_GROUPS)}"
        )
    if correction_shape not in ("smooth", "dead_band"):
        raise InputError(f"correction_shape must be 'smooth' or 'dead_band': {correction_shape!r}")
    sigma_d = float(data_std)
    if not (math.isfinite(sigma_d) and sigma_d > 0):
        raise InputError(f"data_std must be a positive number, got {data_std!r}")
    priors = _prior_std(groups, prior_std)
    stiff_groups = [g for g in groups if g in STIFFNESS_GROUPS]
    if stiff_groups and stiffness is None:
        raise InputError(
            f"group(s) {', '.join(stiff_groups)} are the twist estimator's stiffness: "
            "fit them with the twist estimator"
        )
    from scipy.optimize import least_squares

    nseg, n = model.n_segments, model.n_joints
    qt, ct, ql, cl, wa = _stack(samples, n)
    g0 = np.array(np.broadcast_to(np.asarray(gain_n_per_count, float), (n,)))
    o0 = np.array(np.broadcast_to(np.asarray(offset_counts, float), (n,)))
    if model.corrected:
        k0 = np.array([s.kappa for s in model.segments])
        tc0 = np.array([s.theta_c_rad for s in model.segments])
    else:
        k0, tc0 = np.ones(nseg), np.full(nseg, math.radians(1.0))
    tared = "offset" not in groups
    names: list[str] = []
    x0: list[float] = []
    lo: list[float] = []
    hi: list[float] = []
    sig: list[float] = []
    per_segment = ("kappa", "theta_c", *STIFFNESS_GROUPS)
    for grp in groups:
        m = nseg if grp in per_segment else n
        names += [f"{grp}_{i + 1}" for i in range(m)]
        if grp == "kappa":
            x0 += k0.tolist()
        elif grp == "theta_c":
            x0 += tc0.tolist()
        else:
            x0 += [0.0] * m  # gain: dg_i; offset: counts added to o0; stiffness: log factor
        lo += [_BOUNDS[grp][0]] * m
        hi += [_BOUNDS[grp][1]] * m
        sig += [priors[grp]] * m
    x_nom = np.array(x0)
    w_prior = np.array([0.0 if math.isinf(v) else 1.0 / v for v in sig])

    def unpack(x: Array) -> tuple[Array, Array, Array, Array]:
        k, tc, g, o = k0.copy(), tc0.copy(), g0.copy(), o0.copy()
        i = 0
        for grp in groups:
            m = nseg if grp in per_segment else n
            part = x[i : i + m]
            if grp == "kappa":
                k = part.copy()
            elif grp == "theta_c":
                tc = part.copy()
            elif grp == "gain":
                g = g0 * (1.0 + part)
            elif grp == "offset":
                o = o0 + part
            i += m
        return k, tc, g, o

    def stiff(x: Array) -> Any:
        if stiffness is None:
            return None
        f = {grp: np.zeros(nseg) for grp in STIFFNESS_GROUPS}
        i = 0
        for grp in groups:
            m = nseg if grp in per_segment else n
            if grp in STIFFNESS_GROUPS:
                f[grp] = x[i : i + m]
            i += m
        return stiffness.scaled(np.exp(f["ei"]), np.exp(f["gj"]), np.exp(f["compliance"]))

    from dataclasses import replace

    def corrected(k: Array, tc: Array) -> Any:
        if "kappa" not in groups and "theta_c" not in groups and not model.corrected:
            return model
        return replace(model.with_corrections(k, tc), correction_shape=correction_shape)

    def data_residuals(x: Array) -> Array:
        k, tc, g, o = unpack(x)
        m = corrected(k, tc)
        st = stiff(x)
        w_load = _estimate(m, ql, (cl - o) * g, st)
        if tared:
            r = (w_load - _estimate(m, qt, (ct - o) * g, st) - wa) * _SCALE
        else:
            r = np.concatenate([w_load - wa, _estimate(m, qt, (ct - o) * g, st)]) * _SCALE
        return r.ravel()

    def residuals(x: Array) -> Array:
        # MAP in the data's units: prior rows sigma_d (x - x0) / sigma_p
        return np.concatenate([data_residuals(x), sigma_d * w_prior * (x - x_nom)])

    x_start = np.clip(x_nom, np.array(lo) + 1e-12, np.array(hi) - 1e-12)
    try:
        sol = least_squares(residuals, x_start, bounds=(lo, hi), x_scale="jac", method="trf")
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise EstimationError(f"calibration fit failed: {exc}") from exc
    p = sol.x.size
    m_res = sol.fun.size - p
    r_data = sol.fun[:m_res]
    ssr = float(r_data @ r_data)
    dof = max(m_res - p, 1)
    s2_data = ssr / dof
    jac = np.asarray(sol.jac)
    j_data = jac[:m_res]
    # identifiability: the data Jacobian in prior sigmas per data sigma (no prior: the
    # parameter's own bound span / 4 as its scale)
    scale = np.array(
        [v if not math.isinf(v) else (h - lw) / 4 for v, lw, h in zip(sig, lo, hi, strict=True)]
    )
    sv = np.linalg.svd(j_data * scale / sigma_d, compute_uv=False)
    rank = int(np.sum(sv >= IDENTIFIABLE_SV))
    sv_data = np.linalg.svd(j_data, compute_uv=False)
    condition = float(sv_data[0] / sv_data[-1]) if sv_data[-1] > 0 else math.inf
    # posterior covariance with the data noise max(s, data_std) (the floor is not beaten)
    s2 = max(s2_data, sigma_d**2)
    jtj = j_data.T @ j_data + np.diag((sigma_d * w_prior) ** 2)
    cov = s2 * np.linalg.pinv(jtj)
    k, tc, g, o = unpack(sol.x)
    values = sol.x.copy()
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    prior_out = np.array(sig)  # inf: no prior
    span = np.array(hi) - np.array(lo)
    at_bound = tuple(
        nm
        for nm, x, lw, h, sp in zip(names, sol.x, lo, hi, span, strict=True)
        if min(x - lw, h - x) <= 1e-3 * sp
    )
    stiff_std = np.zeros(0)
    if stiffness is not None:  # relative std per stiffness parameter (prior if not fitted)
        stiff_std = np.repeat([priors[grp] for grp in STIFFNESS_GROUPS], nseg)
        for j, nm in enumerate(names):
            grp, _, idx = nm.rpartition("_")
            if grp in STIFFNESS_GROUPS:
                stiff_std[STIFFNESS_GROUPS.index(grp) * nseg + int(idx) - 1] = std[j]
    i = 0
    for grp in groups:  # report gains in N/count (dg -> g0 (1 + dg))
        m = nseg if grp in per_segment else n
        if grp == "gain":
            values[i : i + m] = g0 * (1.0 + sol.x[i : i + m])
            std[i : i + m] = np.abs(g0) * std[i : i + m]
            prior_out[i : i + m] = np.abs(g0) * prior_out[i : i + m]
        elif grp == "offset":
            values[i : i + m] = o0 + sol.x[i : i + m]
        elif grp in STIFFNESS_GROUPS:  # report the stiffness itself (SI)
            start = np.array(getattr(stiffness, _STIFF_FIELD[grp]))
            values[i : i + m] = start * np.exp(sol.x[i : i + m])
            std[i : i + m] = values[i : i + m] * std[i : i + m]
            prior_out[i : i + m] = values[i : i + m] * prior_out[i : i + m]
        i += m
    return CalibrationFit(
        kappa=k,
        theta_c_rad=tc,
        gain_n_per_count=g,
        offset_counts=o,
        correction_shape=correction_shape,
        fitted=groups,
        names=tuple(names),
        values=values,
        std=std,
        covariance=cov,
        residual_std=math.sqrt(s2_data),
        n_residuals=m_res,
        cost=float(sol.cost),
        success=bool(sol.success),
        message=str(sol.message),
        fit_configs=tuple(dict.fromkeys(s.config for s in samples)),
        prior_std=prior_out,
        rank=rank,
        condition=condition,
        singular_values=sv,
        at_bound=at_bound,
        stiffness=stiff(sol.x),
        stiffness_std=stiff_std,
    )


_STIFF_FIELD = {"ei": "ei_nm2", "gj": "gj_nm2", "compliance": "compliance_m_n"}


def fitted_twist(model: Any, fit: CalibrationFit) -> Any:
    """The twist estimator (estimation.twist.TwistModel) of a twist fit (None otherwise)."""
    if fit.stiffness is None:
        return None
    from continuum_wrench.estimation.twist import TwistModel

    return TwistModel(fitted_model(model, fit), fit.stiffness)


def fitted_model(model: Any, fit: CalibrationFit) -> Any:
    """``model`` with the fitted corrections (unchanged if they were not fitted)."""
    from dataclasses import replace

    if "kappa" not in fit.fitted and "theta_c" not in fit.fitted and not model.corrected:
        return model
    corrected = model.with_corrections(fit.kappa, fit.theta_c_rad)
    return replace(corrected, correction_shape=fit.correction_shape)
