"""The fidelity study's computation: the grid and the bench parts (package doc).

The estimator (eq. 17, bound eq. 22) against the static Cosserat-rod truth: rows and
summary statistics, no files (``fidelity.output`` writes them).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from continuum_wrench.constants import G0, GRAM_FORCE_N
from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.progress import Progress
from continuum_wrench.sim_backend.cosserat import CosseratRobot, solve_by_continuation
from continuum_wrench.sim_backend.cosserat_plant import CosseratPlant
from continuum_wrench.sim_backend.plant import Load, truth_robot

__all__ = [
    "BENCH_CONFIGS_DEG",
    "BENCH_DIRECTION",
    "BENCH_LOADS_G",
    "MODELS",
    "PAPER",
    "WELL_CONDITIONED",
    "FidelityOptions",
    "run_bench",
    "run_grid",
]

#: The paper's reported errors over all components (Experiment I).
PAPER = {
    "force_mean_g": -0.35,
    "force_std_g": 0.94,
    "moment_mean_mnm": 0.11,
    "moment_std_mnm": 1.70,
}

#: Experiment I, the default plan of ``experiments.bench`` (Table III, 15-45 g, 25 mm, -z).
BENCH_CONFIGS_DEG = (
    ("C1", (60.0, -45.0, 30.0, 0.0, 10.0, 150.0)),
    ("C2", (50.0, 90.0, 75.0, 30.0, 10.0, 60.0)),
    ("C3", (60.0, -150.0, 60.0, 45.0, 10.0, 60.0)),
)
BENCH_LOADS_G = (15.0, 25.0, 35.0, 45.0)
BENCH_DIRECTION = (0.0, 0.0, -1.0)

MODELS = ("ideal", "corrected")
#: estimator condition (kappa_1 of the scaled J_nx^T) up to which a pose counts as well
#: conditioned in the statistics (the reference robot's median is about 240)
WELL_CONDITIONED = 1e3
_SCALE = np.array([1e3 / G0] * 3 + [1e3] * 3)  # N, N m -> g, mN m


@dataclass(frozen=True)
class FidelityOptions:
    """Grid size and physics of the study (defaults run in about a minute on 2 cores)."""

    n_configs: int = 40
    loads_per_config: int = 8
    max_load_g: float = 50.0
    probe_length_m: float = 0.025
    gravity: bool = True
    seed: int = 0
    tau_error_n: float = 0.5 * GRAM_FORCE_N
    steps_per_segment: int = 10
    axial_stiffness_scale: float = 1.0
    torsional_stiffness_scale: float = 1.0
    bench: bool = True
    calibration_configs: int = 6

    def __post_init__(self) -> None:
        for name in ("n_configs", "loads_per_config", "steps_per_segment"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise InputError(f"{name} must be a positive integer, got {v!r}")
        if not (isinstance(self.calibration_configs, int) and self.calibration_configs >= 2):
            raise InputError(f"calibration_configs must be >= 2, got {self.calibration_configs!r}")
        for name, lo, hi in (
            ("max_load_g", 0.0, 5000.0),
            ("probe_length_m", 0.0, 1.0),
            ("tau_error_n", 0.0, 100.0),
            ("axial_stiffness_scale", 1e-3, 1e6),
            ("torsional_stiffness_scale", 1e-3, 1e6),
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"{name} must be in [{lo:g}, {hi:g}], got {v!r}")

    @classmethod
    def quick(cls, **kw: Any) -> FidelityOptions:
        """A small grid for tests and a first look (seconds)."""
        kw.setdefault("n_configs", 6)
        kw.setdefault("loads_per_config", 3)
        kw.setdefault("calibration_configs", 3)
        return cls(**kw)


def _psi(bends_deg: Sequence[float], deltas_deg: Sequence[float]) -> np.ndarray:
    psi = np.empty(2 * len(bends_deg))
    psi[0::2] = np.pi / 2 - np.radians(bends_deg)
    psi[1::2] = np.radians(deltas_deg)
    return psi


def _random_configs(rng: np.random.Generator, n: int, lo: float = 10.0, hi: float = 80.0) -> Any:
    return [_psi(rng.uniform(lo, hi, 3), rng.uniform(-180.0, 180.0, 3)) for _ in range(n)]


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _truth_model(o: FidelityOptions) -> CosseratRobot:
    robot = truth_robot(corrected=False, gravity=o.gravity)
    return CosseratRobot(
        robot,
        steps_per_segment=o.steps_per_segment,
        axial_stiffness_scale=o.axial_stiffness_scale,
        torsional_stiffness_scale=o.torsional_stiffness_scale,
    )


def _estimators() -> dict[str, RobotModel]:
    return {"ideal": RobotModel.reference(), "corrected": RobotModel.reference(corrected=True)}


def _loose(model: RobotModel) -> RobotModel:
    """The same model with bend limits wide enough for any pose a deflected robot reaches."""
    from dataclasses import replace

    return replace(
        model, segments=tuple(replace(s, bend_limit_rad=math.pi * 0.99) for s in model.segments)
    )


def _estimate(model: RobotModel, q: np.ndarray, tau: np.ndarray) -> Any:
    psi = model.configuration(q)
    return model.estimate_wrench(psi, tau, tau_error_n=None), psi


def _stats(err: np.ndarray) -> dict[str, float]:
    """Statistics over all components of (N, 3) errors in display units."""
    flat = err.reshape(-1)
    norms = np.linalg.norm(err, axis=-1)
    return {
        "mean": float(np.mean(flat)),
        "std": float(np.std(flat, ddof=1)) if flat.size > 1 else 0.0,
        "rms": float(np.sqrt(np.mean(flat**2))),
        "median_abs": float(np.median(np.abs(flat))),
        "max_abs": float(np.max(np.abs(flat))),
        "norm_median": float(np.median(norms)),
        "norm_p95": float(np.percentile(norms, 95)),
    }


# ---------------------------------------------------------------------- grid
def run_grid(o: FidelityOptions, progress: Progress | None = None) -> dict[str, Any]:
    """Part 1: the estimators against the Cosserat truth over the grid (module doc)."""
    rng = np.random.default_rng(o.seed)
    truth = _truth_model(o)
    est = {k: _loose(m) for k, m in _estimators().items()}
    ideal = est["ideal"]
    e_tau = o.tau_error_n
    rows: list[dict[str, Any]] = []
    per_config: list[dict[str, Any]] = []
    configs = _random_configs(rng, o.n_configs)
    failures = 0
    t0 = time.perf_counter()
    for c, psi in enumerate(configs):
        if progress is not None:
            progress.note(f"grid: configuration {c + 1}/{len(configs)}")
        q = ideal.joint_values(psi)
        base = truth.solve(q)
        tare = {k: _estimate(m, q, base.tau)[0].wrench for k, m in est.items()}
        masses = rng.uniform(0.0, o.max_load_g, o.loads_per_config)
        dirs = _unit_vectors(rng, o.loads_per_config)
        cfg_err = {k: [] for k in MODELS}
        for mass, d in zip(masses, dirs, strict=True):
            load = Load(
                "weight", mass_g=float(mass), direction=tuple(d), probe_length_m=o.probe_length_m
            )

            def wrench(rot: np.ndarray, pos: np.ndarray, ld: Load = load) -> np.ndarray:
                return ld.wrench_on_end_disk(0.0, rot, pos)

            eq = solve_by_continuation(truth, q, wrench, base)
            row: dict[str, Any] = {
                "config": c,
                "psi_deg": np.degrees(psi),
                "mass_g": float(mass),
                "direction": d,
                "applied": eq.wrench * _SCALE,
                "tip_m": eq.tip_pos,
                "tip_arc_m": ideal.tip_pose(psi)[1],
            }
            for k, m in est.items():
                res, _ = _estimate(m, q, eq.tau)
                raw = (res.wrench - eq.wrench) * _SCALE
                tared = (res.wrench - tare[k] - eq.wrench) * _SCALE
                # eq. (22) per component for e on each load cell of the loaded reading
                bound = res.component_bound(e_tau) * _SCALE
                row[f"{k}_tared"] = tared
                row[f"{k}_raw"] = raw
                row[f"{k}_bound"] = bound
                row[f"{k}_condition"] = float(res.condition)
                cfg_err[k].append(tared)
            rows.append(row)
        per_config.append(
            {
                "config": c,
                "psi_deg": np.degrees(psi),
                "tip_m": base.tip_pos,
                **{
                    f"{k}_force_rms_g": float(np.sqrt(np.mean(np.array(cfg_err[k])[:, :3] ** 2)))
                    for k in MODELS
                },
                **{
                    f"{k}_moment_rms_mnm": float(np.sqrt(np.mean(np.array(cfg_err[k])[:, 3:] ** 2)))
                    for k in MODELS
                },
            }
        )
        if progress is not None:
            progress.advance()
    elapsed = time.perf_counter() - t0
    summary: dict[str, Any] = {"n_configs": len(configs), "n_loads": len(rows)}
    for k in MODELS:
        tared = np.array([r[f"{k}_tared"] for r in rows])
        raw = np.array([r[f"{k}_raw"] for r in rows])
        bound = np.array([r[f"{k}_bound"] for r in rows])
        summary[k] = {
            "tared_force_g": _stats(tared[:, :3]),
            "tared_moment_mnm": _stats(tared[:, 3:]),
            "raw_force_g": _stats(raw[:, :3]),
            "raw_moment_mnm": _stats(raw[:, 3:]),
            # fraction of error components the eq. (22) bound for e per load cell covers
            "within_eq22_tared": float(np.mean(np.abs(tared) <= bound)),
            "within_eq22_raw": float(np.mean(np.abs(raw) <= bound)),
            "condition_median": float(np.median([r[f"{k}_condition"] for r in rows])),
        }
        cond = np.array([r[f"{k}_condition"] for r in rows])
        good = cond <= WELL_CONDITIONED
        summary[k]["well_conditioned_fraction"] = float(np.mean(good))
        if np.any(good):
            summary[k]["tared_force_g_well_conditioned"] = _stats(tared[good, :3])
            summary[k]["tared_moment_mnm_well_conditioned"] = _stats(tared[good, 3:])
    summary["tau_error_g"] = e_tau / GRAM_FORCE_N
    summary["elapsed_s"] = elapsed
    summary["failures"] = failures
    return {"rows": rows, "per_config": per_config, "summary": summary}


# ---------------------------------------------------------------------- bench
def _bench_plant(o: FidelityOptions) -> CosseratPlant:
    scenario = {
        "plant": {
            "model": "cosserat",
            "gravity": o.gravity,
            "background": False,
            "update_period_s": 0.0,
            "steps_per_segment": o.steps_per_segment,
            "axial_stiffness_scale": o.axial_stiffness_scale,
            "torsional_stiffness_scale": o.torsional_stiffness_scale,
        }
    }
    from continuum_wrench.sim_backend.truth_plant import plant_from_scenario

    plant = plant_from_scenario(3, scenario)
    assert isinstance(plant, CosseratPlant)
    return plant


def _bench_steps(
    o: FidelityOptions,
    configs: Sequence[tuple[str, Sequence[float]]],
    loads_g: Sequence[float],
    progress: Progress | None,
) -> list[dict[str, Any]]:
    """Run the plan on the Cosserat plant: per load, tare and loaded (q, forces, truth)."""
    plant = _bench_plant(o)
    ideal = _loose(RobotModel.reference())
    t_ns = 0
    q_now = np.zeros(9)
    steps: list[dict[str, Any]] = []
    for name, psi_deg in configs:
        if progress is not None:
            progress.note(f"bench: {name}")
        q_goal = ideal.joint_values(np.radians(psi_deg))
        for k in range(1, 41):  # move there in 40 steps of 5 ms (friction sees the motion)
            t_ns += 5_000_000
            plant.forces_n(t_ns, q_now + (q_goal - q_now) * k / 40)
        q_now = q_goal.copy()
        plant.set_loads([])
        t_ns += 500_000_000
        tare = plant.forces_n(t_ns, q_now).copy()
        for mass in loads_g:
            plant.set_loads(
                [
                    {
                        "kind": "weight",
                        "mass_g": float(mass),
                        "direction": list(BENCH_DIRECTION),
                        "probe_length_m": o.probe_length_m,
                    }
                ]
            )
            t_ns += 500_000_000
            loaded = plant.forces_n(t_ns, q_now).copy()
            truth = plant.truth()
            steps.append(
                {
                    "config": name,
                    "psi_deg": tuple(psi_deg),
                    "load_g": float(mass),
                    "q": q_now.copy(),
                    "tau_tare": tare,
                    "tau_load": loaded,
                    "applied": truth["wrench"].copy(),
                }
            )
        plant.set_loads([])
        if progress is not None:
            progress.advance()
    plant.close()
    return steps


def _calibration(
    o: FidelityOptions, progress: Progress | None
) -> tuple[RobotModel | None, str, Any]:
    """Kinematic corrections fitted on other configurations, or (None, reason, None)."""
    try:
        from continuum_wrench.estimation import calibration as cal
    except ImportError as exc:
        return None, f"not available: continuum_wrench.estimation.calibration ({exc})", None
    rng = np.random.default_rng(o.seed + 1000)
    configs = [
        (f"K{i + 1}", tuple(np.degrees(p).round(3).tolist()))
        for i, p in enumerate(_random_configs(rng, o.calibration_configs, 20.0, 75.0))
    ]
    steps = _bench_steps(o, configs, BENCH_LOADS_G, progress)
    samples = [
        cal.BenchSample(
            config=s["config"],
            load_g=s["load_g"],
            positions_tare_m=s["q"],
            counts_tare=s["tau_tare"],
            positions_load_m=s["q"],
            counts_load=s["tau_load"],
            applied_wrench=s["applied"],
        )
        for s in steps
    ]
    try:
        fit = cal.fit_calibration(
            RobotModel.reference(), samples, 1.0, 0.0, fit=("kappa", "theta_c")
        )
        model = cal.fitted_model(RobotModel.reference(), fit)
    except Exception as exc:  # another engineer's module: report, never crash the study
        return (
            None,
            f"not available: the calibration fit failed ({type(exc).__name__}: {exc})",
            None,
        )
    info = {
        "configs": [c for c, _ in configs],
        "psi_deg": [list(p) for _, p in configs],
        "kappa": fit.kappa.tolist(),
        "theta_c_deg": np.degrees(fit.theta_c_rad).tolist(),
        "residual_std": fit.residual_std,
        "success": fit.success,
    }
    return model, "fitted", info


def run_bench(o: FidelityOptions, progress: Progress | None = None) -> dict[str, Any]:
    """Part 2: Experiment I's default plan against the Cosserat plant (module doc)."""
    steps = _bench_steps(o, BENCH_CONFIGS_DEG, BENCH_LOADS_G, progress)
    models: dict[str, RobotModel | None] = dict(_estimators())
    cal_model, cal_status, cal_info = _calibration(o, progress)
    models["calibrated"] = cal_model
    rows = []
    for s in steps:
        row = {k: s[k] for k in ("config", "psi_deg", "load_g")}
        row["applied"] = s["applied"] * _SCALE
        for k, m in models.items():
            if m is None:
                continue
            lm = _loose(m)
            w_load, _ = _estimate(lm, s["q"], s["tau_load"])
            w_tare, _ = _estimate(lm, s["q"], s["tau_tare"])
            sensed = (w_load.wrench - w_tare.wrench) * _SCALE
            row[f"{k}_sensed"] = sensed
            row[f"{k}_error"] = sensed - row["applied"]
        rows.append(row)
    summary: dict[str, Any] = {"calibration": cal_status, "calibration_fit": cal_info}
    for k, m in models.items():
        if m is None:
            continue
        err = np.array([r[f"{k}_error"] for r in rows])
        summary[k] = {"force_g": _stats(err[:, :3]), "moment_mnm": _stats(err[:, 3:])}
    return {"rows": rows, "summary": summary}
