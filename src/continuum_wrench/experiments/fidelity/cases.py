"""The fidelity study's cases (issue 15 item 4): every truth x every estimator.

Truths (:data:`TRUTHS`, the simulated rig's plants, ``sim_backend.truth_plant``): ``arc``
(the default plant: the estimator's own arc model with Table II corrections, gravity and
preload), ``cosserat_hole_fit_0`` / ``cosserat_hole_fit_1`` (``sim://?plant=cosserat&
hole_fit=F``: the physically valid Cosserat rod, torsion from loose or tight disk holes) and
``rods`` (``sim://?plant=rods``: every backbone its own rod, tight disks). Estimators
(:data:`ESTIMATORS`): ``paper`` (eqs. 16/17) and ``twist`` (``estimation.twist``).

**Bench** (:func:`device_bench`): the Experiment I default plan of ``experiments.bench``
(C1, C2, the sideways C1s, C2s, and C3; 15-45 g at a 25 mm probe) on the truth plant
through the simulated board's own device model, ``sim_backend.devices.model.DeviceModel``
(load-cell noise 0.5 gf, 12-bit counts at 100 counts/N, per-channel gain and offset errors
and drift drawn from the seed; the actuators' velocity/acceleration profile, backlash and
encoder counts), with the plant's backbone friction (``plant.backbone_friction``) at
:data:`FRICTIONS_GF` (Coulomb; static 1.5 x, the plants' default ratio 0.45 / 0.3). The
driver is this module's: it does in lockstep what ``bench run`` does through the service
(the moves of ``daq.motion.plan_move``, settle, reseat by 1 deg, tare window, per load:
hang it, settle, reseat, load window; window = mean of the samples' counts and of the
actuator feedback), without the wire, the service loop and the recording (measured: a
``bench run`` on ``sim://?plant=cosserat&hole_fit=1&clock=virtual`` takes 2.0 min, on
``plant=rods`` 2.7 min, on a loaded 2-core machine; the numbers are in docs/experiments.md).
Nothing of the noise, quantisation, gains or friction is written here: they are the
device model's and the plant's own code. One data set per truth x friction serves both
estimators: each is calibrated with the project's default ``calibrate`` fit
(``experiments.calibration_io.run_calibration``: paper kappa, theta_c, gain; twist the same
plus ei, gj, compliance) on C1, C1s, C2, C2s and evaluated on the held-out C3.

**Grid** (:func:`run_truth_grid`): ``n_configs`` seeded configurations (bends 10-80 deg,
any plane) x ``loads_per_config`` weights (2-50 g at the probe tip; every second load
horizontal, a sideways pull, the others uniform on the sphere) on each truth, the plant
solved without friction or board (the model-form error alone), each estimator as it was
calibrated on that truth's 0.3 gf bench (its kinematics and stiffness; the load-cell gains
are the board's, not used on the truth's own forces). Errors are tared (minus the estimate
of the unloaded robot at the same actuator positions).

**Statistics** (:func:`error_stats`): over the error vectors of the loads, in g and mN m:
mean and std (ddof 1) over all components, p95 and max of the vector norm, each with a
percentile bootstrap 95 % confidence interval over the loads (:func:`bootstrap_ci`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from continuum_wrench.actuation.messages import (
    ActuatorFeedback,
    ActuatorSetpoints,
    Command,
    DeviceCommand,
    HostHeartbeat,
    LoadCellSample,
)
from continuum_wrench.actuation.units import Calibration, LoadCellCalibration
from continuum_wrench.constants import G0, GRAM_FORCE_N
from continuum_wrench.daq.motion import plan_move
from continuum_wrench.errors import ConvergenceError, InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.calibration import (
    BenchSample,
    CalibrationFit,
    fitted_model,
    sensed_wrenches,
)
from continuum_wrench.estimation.twist import MAX_PIECES
from continuum_wrench.experiments.bench import BenchPlan, load_plan
from continuum_wrench.experiments.calibration_io import (
    BenchData,
    RecordedBoard,
    run_calibration,
    twist_start,
)
from continuum_wrench.experiments.fidelity.study import WELL_CONDITIONED
from continuum_wrench.progress import Progress
from continuum_wrench.sim_backend.devices.model import DeviceConfig, DeviceModel
from continuum_wrench.sim_backend.truth_plant import plant_from_scenario

__all__ = [
    "ESTIMATORS",
    "FRICTIONS_GF",
    "STATIC_OVER_COULOMB",
    "TRUTHS",
    "CaseOptions",
    "DeviceBench",
    "bootstrap_ci",
    "calibrate_bench",
    "case_plan",
    "case_steps",
    "device_bench",
    "error_stats",
    "grid_errors",
    "grid_estimators",
    "quick_plan",
    "run_cases",
    "run_truth_grid",
    "truth_plant",
]

#: the truths by the study's names: their ``[plant]`` tables (sim://?plant=...)
TRUTHS: dict[str, dict[str, Any]] = {
    "arc": {"model": "arc"},
    "cosserat_hole_fit_0": {"model": "cosserat", "hole_fit": 0.0},
    "cosserat_hole_fit_1": {"model": "cosserat", "hole_fit": 1.0},
    "rods": {"model": "rods"},
}
ESTIMATORS = ("paper", "twist")
#: backbone friction of the bench (Coulomb, gram-force): the simulated rig's default and
#: the paper's rig (about 10 g, issue 15)
FRICTIONS_GF = (0.3, 10.0)
#: static over Coulomb friction (the plants' defaults: 0.45 / 0.3 gf)
STATIC_OVER_COULOMB = 1.5
#: the host's command limits (actuation.limits.CommandLimits defaults) for the moves
VELOCITY_MAX_M_S = 0.02
ACCELERATION_MAX_M_S2 = 2.0
#: actuators within this of their last setpoints count as arrived (the session's)
SETTLED_M = 2e-6
_SCALE = np.array([1e3 / G0] * 3 + [1e3] * 3)  # N, N m -> g, mN m
#: the board's sample rate in the quick study (the full one: the board's 1 kHz)
QUICK_SAMPLE_RATE_HZ = 200.0
#: the plants re-solve at most this often while the actuators move: the full study and the
#: quick one (s). The real rig's Cosserat plant solves in the background at 5 ms, which a
#: 7-13 ms solve (rods 24-39 ms) cannot keep; a reading's friction state depends only on
#: the direction of the last motion, which any period resolves
UPDATE_PERIOD_S = 0.05
QUICK_UPDATE_PERIOD_S = 0.1


@dataclass(frozen=True)
class CaseOptions:
    """What the cases take (defaults: the full study)."""

    truths: tuple[str, ...] = tuple(TRUTHS)
    frictions_gf: tuple[float, ...] = FRICTIONS_GF
    n_configs: int = 40
    loads_per_config: int = 8
    max_load_g: float = 50.0
    probe_length_m: float = 0.025
    seed: int = 0
    bootstrap: int = 1000
    quick: bool = False
    #: run the benches (False: the grid only, its estimators uncalibrated)
    bench: bool = True
    #: processes the truths run in (1: this one)
    jobs: int = 1
    #: the plants re-solve at most this often while the actuators move (s; None: the
    #: study's :data:`UPDATE_PERIOD_S`, quick :data:`QUICK_UPDATE_PERIOD_S`)
    update_period_s: float | None = None
    #: the twist estimator's elements per segment (its fit and its grid estimates)
    twist_pieces: int = 1

    @classmethod
    def for_quick(cls, **kw: Any) -> CaseOptions:
        """The quick study (tests, a first look): :func:`quick_plan`, 3 x 2 grid loads."""
        kw.setdefault("n_configs", 3)
        kw.setdefault("loads_per_config", 2)
        kw.setdefault("bootstrap", 200)
        return cls(quick=True, **kw)

    def __post_init__(self) -> None:
        bad = [t for t in self.truths if t not in TRUTHS]
        if bad or not self.truths:
            raise InputError(f"unknown truth(s) {bad}; choose from {', '.join(TRUTHS)}")
        if not self.frictions_gf or any(
            not (math.isfinite(f) and 0 <= f <= 100) for f in self.frictions_gf
        ):
            raise InputError(f"frictions_gf must be in [0, 100] gf, got {self.frictions_gf}")
        for name in ("n_configs", "loads_per_config", "bootstrap", "jobs"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise InputError(f"{name} must be a positive integer, got {v!r}")
        tp = self.twist_pieces
        if isinstance(tp, bool) or not (isinstance(tp, int) and 1 <= tp <= MAX_PIECES):
            raise InputError(f"twist_pieces must be an integer in 1..{MAX_PIECES}, got {tp!r}")


def quick_plan() -> BenchPlan:
    """The default plan, shortened for tests: 20 and 45 g, short settles and windows, the
    board at :data:`QUICK_SAMPLE_RATE_HZ`."""
    plan = load_plan(None)
    configs = tuple(replace(c, loads_g=(20.0, 45.0)) for c in plan.configs)
    return replace(
        plan,
        configs=configs,
        move_duration_s=None,
        settle_s=0.05,
        load_settle_s=0.05,
        window_s=0.05,
        reseat_duration_s=0.1,
        sample_rate_hz=QUICK_SAMPLE_RATE_HZ,
    )


def truth_plant(
    truth: str, friction_gf: float = 0.0, update_period_s: float = 0.005, loads: Any = ()
) -> Any:
    """The truth plant ``truth`` (:data:`TRUTHS`) with Coulomb friction ``friction_gf``
    (static :data:`STATIC_OVER_COULOMB` x), solving inline (no background thread)."""
    table = dict(TRUTHS[truth])
    table["friction_coulomb_n"] = friction_gf * GRAM_FORCE_N
    table["friction_static_n"] = STATIC_OVER_COULOMB * friction_gf * GRAM_FORCE_N
    table["update_period_s"] = update_period_s
    if table["model"] != "arc":
        table["background"] = False
    return plant_from_scenario(3, {"plant": table, "load": list(loads)})


# ---------------------------------------------------------------------- the bench
@dataclass(frozen=True)
class _Window:
    positions_m: np.ndarray
    counts: np.ndarray
    truth_wrench: np.ndarray


class DeviceBench:
    """The simulated board (``DeviceModel``) on a plant, driven in lockstep by a host that
    does what the bench's session does: heartbeats, ENABLE, setpoints in encoder counts
    along ``daq.motion`` moves, positions from the board's ACTUATOR_FEEDBACK."""

    def __init__(self, plant: Any, config: DeviceConfig, model: RobotModel) -> None:
        self.plant = plant
        self.config = config
        self.device = DeviceModel(config, plant)
        self.encoder = config.encoder
        self.model = model
        self.period_ns = round(config.sample_period_s * 1e9)
        self.t_ns = 0
        n = model.n_joints
        self.positions_m = np.zeros(n)
        self.setpoints_m = np.zeros(n)
        self.psi = np.array([math.pi / 2, 0.0] * model.n_segments)
        self.samples = 0
        self.device.handle(HostHeartbeat(0), 0)
        self.tick()
        self.device.handle(DeviceCommand(Command.ENABLE), self.t_ns)

    def tick(self, setpoints_m: np.ndarray | None = None) -> tuple[int, ...] | None:
        """One sample period: the host's heartbeat (lockstep grant), setpoints, the board."""
        self.t_ns += self.period_ns
        dev = self.device
        dev.note_host_alive(self.t_ns)
        if setpoints_m is not None:
            dev.handle(ActuatorSetpoints(self.encoder.to_counts(setpoints_m)), self.t_ns)
        counts = None
        for msg in dev.tick(self.t_ns):
            if isinstance(msg, LoadCellSample):
                counts = msg.counts
            elif isinstance(msg, ActuatorFeedback):
                self.positions_m = self.encoder.to_m(msg.positions_counts)
        self.samples += 1
        return counts

    def wait(self, n: int) -> None:
        for _ in range(n):
            self.tick()

    def move_to(self, psi: np.ndarray, duration_s: float | None) -> None:
        """A planned move (``daq.motion.plan_move`` within the host's limits), then wait
        until the feedback shows the actuators at the last setpoints."""
        traj = plan_move(
            self.model, self.psi, psi, VELOCITY_MAX_M_S, ACCELERATION_MAX_M_S2, duration_s
        )
        dt = self.config.sample_period_s
        steps = max(1, math.ceil(traj.duration_s / dt))
        for k in range(1, steps + 1):
            self.tick(traj.setpoints_at(k * dt))
        self.setpoints_m = traj.setpoints_at(traj.duration_s)
        self.psi = np.asarray(psi, float).copy()
        for _ in range(3000):
            if float(np.max(np.abs(self.positions_m - self.setpoints_m))) <= SETTLED_M:
                break
            self.tick()

    def reseat(self, psi: np.ndarray, plan: BenchPlan) -> None:
        """``experiments.bench``'s reseat: bend by ``reseat_deg`` and come back, settle."""
        if plan.reseat_deg <= 0.0:
            return
        step = np.zeros_like(psi)
        step[0::2] = math.radians(plan.reseat_deg)
        away = psi + step
        limits = np.array([seg.bend_limit_rad for seg in self.model.segments])
        if np.any(away[0::2] > limits):
            away = psi - step
        self.move_to(away, plan.reseat_duration_s)
        self.move_to(psi, plan.reseat_duration_s)
        self.wait(plan.samples(plan.settle_s))

    def window(self, n: int) -> _Window:
        """Means over the next ``n`` samples (counts; positions from the feedback)."""
        counts = np.zeros(self.model.n_joints)
        pos = np.zeros(self.model.n_joints)
        got = 0
        for _ in range(n):
            c = self.tick()
            if c is None:
                continue
            counts += np.asarray(c, float)
            pos += self.positions_m
            got += 1
        truth = np.asarray(self.plant.truth()["wrench"], float)
        return _Window(pos / max(got, 1), counts / max(got, 1), truth.copy())


def device_bench(
    truth: str,
    friction_gf: float,
    plan: BenchPlan | None = None,
    seed: int = 0,
    update_period_s: float = UPDATE_PERIOD_S,
    progress: Callable[[str], None] | None = None,
    advance: Callable[[], None] | None = None,
) -> BenchData:
    """Experiment I's plan on ``truth`` through the simulated board (module doc);
    ``progress`` gets a note per configuration, ``advance`` is called after each."""
    plan = plan or load_plan(None)
    plant = truth_plant(truth, friction_gf, update_period_s)
    config = DeviceConfig(seed=seed, sample_period_s=1.0 / plan.sample_rate_hz)
    model = RobotModel.reference()
    bench = DeviceBench(plant, config, model)
    samples: list[BenchSample] = []
    try:
        for cfg in plan.configs:
            if progress is not None:
                progress(f"{truth} {friction_gf:g} gf: {cfg.name}")
            psi = np.radians(np.asarray(cfg.psi_deg, float))
            model.check_psi(psi)
            plant.set_loads([])
            bench.move_to(psi, plan.move_duration_s)
            bench.wait(plan.samples(plan.settle_s))
            bench.reseat(psi, plan)
            tare = bench.window(plan.samples(plan.window_s))
            if cfg.direction is None:
                raise InputError(f"config {cfg.name}: the study's bench takes directions only")
            for mass in cfg.loads_g:
                plant.set_loads(
                    [
                        {
                            "kind": "weight",
                            "mass_g": mass,
                            "direction": list(cfg.direction),
                            "probe_length_m": plan.probe_length_m,
                        }
                    ]
                )
                bench.wait(plan.samples(plan.load_settle_s))
                bench.reseat(psi, plan)
                win = bench.window(plan.samples(plan.window_s))
                samples.append(
                    BenchSample(
                        cfg.name,
                        mass,
                        tare.positions_m,
                        tare.counts,
                        win.positions_m,
                        win.counts,
                        win.truth_wrench - tare.truth_wrench,
                    )
                )
            plant.set_loads([])
            if advance is not None:
                advance()
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()
    n = model.n_joints
    # what the host reads the cells with: the range the board reports (DEVICE_INFO)
    info = bench.device.info()
    cal = replace(
        Calibration.default(model.n_segments),
        load_cells=LoadCellCalibration(
            n_channels=n,
            gain_n_per_count=(1.0 / info.counts_per_n,) * n,
            offset_counts=(float(info.offset_counts),) * n,
        ),
    )
    return BenchData(
        tuple(samples),
        model,
        cal,
        f"device-path bench: {truth}, {friction_gf:g} gf",
        RecordedBoard(info.board_id, info.counts_per_n, info.offset_counts),
    )


def _held_out_errors(data: BenchData, fit: CalibrationFit, held: Sequence[str]) -> np.ndarray:
    """Tared errors (N, 6) in g and mN m of the held-out samples with the fitted estimator."""
    test = [s for s in data.samples if s.config in held]
    model = fitted_model(data.model, fit)
    sensed = sensed_wrenches(
        model, test, fit.gain_n_per_count, fit.offset_counts, stiffness=fit.stiffness
    )
    applied = np.array([s.applied_wrench for s in test])
    return (sensed - applied) * _SCALE


def calibrate_bench(data: BenchData, estimator: str, twist_pieces: int = 1) -> dict[str, Any]:
    """The default ``calibrate`` fit for ``estimator`` on ``data`` (last config held out):
    the fit, its summary, and the held-out errors (N, 6) in g and mN m; the twist
    estimator's with ``twist_pieces`` elements per segment."""
    t0 = time.perf_counter()
    pieces = twist_pieces if estimator == "twist" else None
    fit, summary = run_calibration(data, estimator=estimator, twist_pieces=pieces)
    errors = _held_out_errors(data, fit, summary["held_out_configs"])
    return {
        "fit": fit,
        "summary": summary,
        "errors": errors,
        "elapsed_s": time.perf_counter() - t0,
    }


# ---------------------------------------------------------------------- statistics
def bootstrap_ci(
    rows: np.ndarray,
    stat: Callable[[np.ndarray], float],
    n_boot: int,
    rng: np.random.Generator,
    level: float = 0.95,
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``stat`` over resampled rows (loads)."""
    n = len(rows)
    if n < 2:
        v = stat(rows) if n else math.nan
        return v, v
    idx = rng.integers(0, n, size=(n_boot, n))
    vals = np.array([stat(rows[i]) for i in idx])
    a = (1.0 - level) / 2.0
    lo, hi = np.nanquantile(vals, [a, 1.0 - a])
    return float(lo), float(hi)


def _mean(e: np.ndarray) -> float:
    return float(np.mean(e))


def _std(e: np.ndarray) -> float:
    flat = e.reshape(-1)
    return float(np.std(flat, ddof=1)) if flat.size > 1 else 0.0


def _p95(e: np.ndarray) -> float:
    return float(np.percentile(np.linalg.norm(e, axis=-1), 95))


def _max(e: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(e, axis=-1)))


_STATS: dict[str, Callable[[np.ndarray], float]] = {
    "mean": _mean,
    "std": _std,
    "p95": _p95,
    "max": _max,
}


def error_stats(err: np.ndarray, n_boot: int, seed: int = 0) -> dict[str, Any]:
    """Mean, std (over components), p95, max (of the norm) of (N, 3) errors, each with a
    bootstrap 95 % interval (``ci``: [lo, hi]); the interval always holds the estimate."""
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {"n": len(err)}
    ci: dict[str, list[float]] = {}
    for name, fn in _STATS.items():
        v = fn(err) if len(err) else math.nan
        lo, hi = bootstrap_ci(err, fn, n_boot, rng)
        out[name] = v
        ci[name] = [min(lo, v), max(hi, v)]  # a percentile interval can miss a max's value
    out["ci"] = ci
    return out


# ---------------------------------------------------------------------- the grid
def _grid_loads(o: CaseOptions) -> list[dict[str, Any]]:
    """The grid's configurations and loads (seeded; the same for every truth)."""
    rng = np.random.default_rng(o.seed + 7)
    model = RobotModel.reference()
    out = []
    for c in range(o.n_configs):
        psi = np.empty(6)
        psi[0::2] = np.pi / 2 - np.radians(rng.uniform(10.0, 80.0, 3))
        psi[1::2] = np.radians(rng.uniform(-180.0, 180.0, 3))
        loads = []
        for k in range(o.loads_per_config):
            mass = float(rng.uniform(2.0, o.max_load_g))
            if k % 2:  # sideways: a horizontal pull over a pulley
                a = rng.uniform(-np.pi, np.pi)
                d = np.array([math.cos(a), math.sin(a), 0.0])
            else:
                d = rng.normal(size=3)
                d /= np.linalg.norm(d)
            loads.append({"mass_g": mass, "direction": d, "sideways": bool(k % 2)})
        out.append({"config": c, "psi": psi, "q": model.joint_values(psi), "loads": loads})
    return out


def run_truth_grid(
    truth: str,
    o: CaseOptions,
    progress: Callable[[str], None] | None = None,
    advance: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """The grid on one truth: per load the actuator positions, the true backbone forces
    unloaded and loaded, and the true wrench (no friction, no board). ``advance`` is
    called after each configuration."""
    configs = _grid_loads(o)
    plant = truth_plant(truth, 0.0, 0.0)
    rows: list[dict[str, Any]] = []
    failures: list[str] = []
    t_ns = 0
    t0 = time.perf_counter()
    # a pose the truth cannot hold overflows its shooting before it gives up (counted)
    quiet = np.errstate(over="ignore", invalid="ignore", divide="ignore")
    try:
        with quiet:
            for cfg in configs:
                if progress is not None:
                    progress(f"grid {truth}: configuration {cfg['config'] + 1}/{len(configs)}")
                q = cfg["q"]
                try:
                    plant.set_loads([])
                    t_ns += 1_000_000
                    plant.forces_n(t_ns, q)
                    base = np.asarray(plant.truth()["tau_true_n"], float).copy()
                    for ld in cfg["loads"]:
                        plant.set_loads(
                            [
                                {
                                    "kind": "weight",
                                    "mass_g": ld["mass_g"],
                                    "direction": ld["direction"].tolist(),
                                    "probe_length_m": o.probe_length_m,
                                }
                            ]
                        )
                        t_ns += 1_000_000
                        plant.forces_n(t_ns, q)
                        tr = plant.truth()
                        rows.append(
                            {
                                "config": cfg["config"],
                                "psi": cfg["psi"],
                                "q": q,
                                "mass_g": ld["mass_g"],
                                "direction": ld["direction"],
                                "sideways": ld["sideways"],
                                "tau_tare": base,
                                "tau_load": np.asarray(tr["tau_true_n"], float).copy(),
                                "applied": np.asarray(tr["wrench"], float).copy(),
                            }
                        )
                except ConvergenceError as exc:  # a truth that cannot hold the pose: skip it
                    failures.append(f"configuration {cfg['config']}: {exc}")
                    close = getattr(plant, "close", None)
                    if callable(close):
                        close()
                    plant = truth_plant(truth, 0.0, 0.0)
                    t_ns = 0
                if advance is not None:
                    advance()
    finally:
        close = getattr(plant, "close", None)
        if callable(close):
            close()
    return {"rows": rows, "failures": failures, "elapsed_s": time.perf_counter() - t0}


def grid_estimators(
    cal: Mapping[str, Any] | None, twist_pieces: int = 1
) -> dict[str, tuple[Any, Any]]:
    """(model, twist stiffness or None) per estimator: as calibrated on the 0.3 gf bench
    (``cal[estimator]`` from :func:`calibrate_bench`), else the uncalibrated start (the
    twist estimator's for ``twist_pieces`` elements per segment)."""
    ref = RobotModel.reference()
    out: dict[str, tuple[Any, Any]] = {}
    for est in ESTIMATORS:
        if cal is not None and est in cal:
            fit = cal[est]["fit"]
            out[est] = (fitted_model(ref, fit), fit.stiffness)
        else:
            stiff = None
            if est == "twist":
                nominal = BenchData((), ref, Calibration.default(3), "nominal")
                stiff = twist_start(nominal, twist_pieces)
            out[est] = (ref, stiff)
    return out


def grid_errors(rows: Sequence[Mapping[str, Any]], model: Any, stiffness: Any) -> dict[str, Any]:
    """Tared errors (N, 6) in g and mN m of one estimator over the grid's loads; the pose's
    condition (eq. 17 of the ideal model at the loaded forces, ``condition``) and, for the
    twist estimator, where its model converged to a stable state in both the tare and the
    loaded estimate (``valid``; elsewhere its estimate is the paper's with its fit's
    corrections)."""
    samples = [
        BenchSample("grid", r["mass_g"], r["q"], r["tau_tare"], r["q"], r["tau_load"], r["applied"])
        for r in rows
    ]
    if not samples:
        empty = np.zeros(0)
        return {"errors": np.zeros((0, 6)), "valid_fraction": math.nan, "valid": empty > 0,
                "condition": empty}  # fmt: skip
    sensed = sensed_wrenches(model, samples, 1.0, 0.0, stiffness=stiffness)
    applied = np.array([r["applied"] for r in rows])
    q = np.array([r["q"] for r in rows])
    ideal = RobotModel.reference()
    loose = replace(
        ideal, segments=tuple(replace(g, bend_limit_rad=math.pi) for g in ideal.segments)
    )
    cond = np.asarray(
        loose.estimate_wrench_batch(
            loose.configuration(q), np.array([r["tau_load"] for r in rows])
        ).condition,
        float,
    )
    valid = np.ones(len(rows), dtype=bool)
    fraction = math.nan
    if stiffness is not None:
        from continuum_wrench.estimation.twist import TwistModel

        tm = TwistModel(model, stiffness)
        load = tm.estimate_batch(q, np.array([r["tau_load"] for r in rows]))
        tare = tm.estimate_batch(q, np.array([r["tau_tare"] for r in rows]))
        valid = np.asarray(load.valid, bool) & np.asarray(tare.valid, bool)
        fraction = float(np.mean(valid))
    return {
        "errors": (sensed - applied) * _SCALE,
        "valid_fraction": fraction,
        "valid": valid,
        "condition": cond,
    }


def _subset(e: np.ndarray, mask: np.ndarray, o: CaseOptions) -> dict[str, Any]:
    """Statistics of the loads in ``mask``: their fraction, force and moment."""
    sub = e[mask]
    return {
        "fraction": float(np.mean(mask)) if mask.size else math.nan,
        "force_g": error_stats(sub[:, :3], o.bootstrap, o.seed) if len(sub) else None,
        "moment_mNm": error_stats(sub[:, 3:], o.bootstrap, o.seed) if len(sub) else None,
    }


# ---------------------------------------------------------------------- all cases
def case_plan(o: CaseOptions) -> BenchPlan:
    """The bench plan of the cases: the default plan (quick: :func:`quick_plan`)."""
    return quick_plan() if o.quick else load_plan(None)


def case_steps(o: CaseOptions) -> int:
    """Progress steps of :func:`run_cases`: one per configuration, bench and grid."""
    benches = len(o.truths) * len(o.frictions_gf) if o.bench else 0
    return benches * len(case_plan(o).configs) + len(o.truths) * o.n_configs


def _period(o: CaseOptions) -> float:
    if o.update_period_s is not None:
        return o.update_period_s
    return QUICK_UPDATE_PERIOD_S if o.quick else UPDATE_PERIOD_S


def _run_truth(
    o: CaseOptions,
    truth: str,
    note: Callable[[str], None] | None = None,
    advance: Callable[[], None] | None = None,
) -> tuple[dict[tuple[str, float], dict[str, Any]], dict[str, Any], dict[str, float]]:
    """One truth's benches (one per friction, both estimators calibrated on each) and
    grid: (bench parts by (truth, friction), grid part, timing)."""
    plan = case_plan(o)
    bench: dict[tuple[str, float], dict[str, Any]] = {}
    timing: dict[str, float] = {}
    for f in o.frictions_gf if o.bench else ():
        t0 = time.perf_counter()
        data = device_bench(truth, f, plan, o.seed, _period(o), note, advance)
        t_run = time.perf_counter() - t0
        cal = {}
        for est in ESTIMATORS:
            if note is not None:
                note(f"{truth} {f:g} gf: calibrating {est}")
            cal[est] = calibrate_bench(data, est, o.twist_pieces)
        bench[(truth, f)] = {"data": data, "cal": cal, "run_s": t_run}
        timing[f"bench {truth} {f:g} gf"] = t_run
        for est in ESTIMATORS:
            timing[f"calibrate {est} {truth} {f:g} gf"] = cal[est]["elapsed_s"]
    t0 = time.perf_counter()
    truth_grid = run_truth_grid(truth, o, note, advance)
    ref_f: float | None = None
    if o.bench:
        ref_f = min(o.frictions_gf, key=lambda v: abs(v - FRICTIONS_GF[0]))
    ests = grid_estimators(None if ref_f is None else bench[(truth, ref_f)]["cal"], o.twist_pieces)
    per_est = {est: grid_errors(truth_grid["rows"], m, s) for est, (m, s) in ests.items()}
    grid = {**truth_grid, "estimators": per_est, "calibrated_at_gf": ref_f}
    timing[f"grid {truth}"] = time.perf_counter() - t0
    return bench, grid, timing


def run_cases(o: CaseOptions, progress: Progress | None = None) -> dict[str, Any]:
    """Bench (per truth x friction, both estimators) and grid (per truth, both
    estimators), with the statistics and the contract rows (module doc). ``progress``
    advances once per configuration of every bench and grid (:func:`case_steps`); with
    ``o.jobs`` > 1 the truths run in that many processes (progress per finished truth)."""

    def note(text: str) -> None:
        if progress is not None:
            progress.note(text)

    def advance() -> None:
        if progress is not None:
            progress.advance()

    parts: dict[str, Any] = {}
    if o.jobs > 1 and len(o.truths) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        per_truth = case_steps(replace(o, truths=o.truths[:1]))
        # the slowest truths first, so that the workers finish together
        order = sorted(o.truths, key=lambda t: -_COST.get(t, 1.0))
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(min(o.jobs, len(order)), mp_context=ctx) as pool:
            futs = {pool.submit(_run_truth, o, t): t for t in order}
            for fut in as_completed(futs):
                parts[futs[fut]] = fut.result()
                note(f"{futs[fut]} done")
                if progress is not None:
                    progress.advance(per_truth)
    else:
        for truth in o.truths:
            parts[truth] = _run_truth(o, truth, note, advance)
    bench: dict[tuple[str, float], dict[str, Any]] = {}
    grid: dict[str, dict[str, Any]] = {}
    timing: dict[str, float] = {}
    for truth in o.truths:  # the rows in the order of o.truths, however they ran
        b, g, t = parts[truth]
        bench.update(b)
        grid[truth] = g
        timing.update(t)
    return _tables(o, bench, grid, timing)


#: relative run time of the truths (the order of the parallel runs)
_COST = {"rods": 4.0, "cosserat_hole_fit_0": 2.0, "cosserat_hole_fit_1": 1.5, "arc": 1.0}


def _tables(
    o: CaseOptions,
    bench: Mapping[tuple[str, float], Mapping[str, Any]],
    grid: Mapping[str, Mapping[str, Any]],
    timing: Mapping[str, float],
) -> dict[str, Any]:
    """The contract rows (``bench``, ``grid``) with their statistics beside them."""
    bench_rows = []
    for (truth, f), b in bench.items():
        for est in ESTIMATORS:
            c = b["cal"][est]
            s = c["summary"]
            held = s["after"]["held_out"]
            before = s["before"]["held_out"]
            e = c["errors"]
            bench_rows.append(
                {
                    "truth": truth,
                    "estimator": est,
                    "friction_gf": float(f),
                    "force_std_g": float(held["force"]["std_g"]),
                    "moment_std_mNm": float(held["moment"]["std_mNm"]),
                    "held_out": list(s["held_out_configs"]),
                    "fitted": list(s["fitted_configs"]),
                    "n": len(e),
                    "force_g": error_stats(e[:, :3], o.bootstrap, o.seed),
                    "moment_mNm": error_stats(e[:, 3:], o.bootstrap, o.seed),
                    "before_force_std_g": float(before["force"]["std_g"]),
                    "before_moment_std_mNm": float(before["moment"]["std_mNm"]),
                    "calibration_warnings": list(s["warnings"]),
                    "twist": s["twist"],
                }
            )
    grid_rows = []
    for truth, g in grid.items():
        for est in ESTIMATORS:
            ge = g["estimators"][est]
            e = ge["errors"]
            fs = error_stats(e[:, :3], o.bootstrap, o.seed)
            ms = error_stats(e[:, 3:], o.bootstrap, o.seed)
            grid_rows.append(
                {
                    "truth": truth,
                    "estimator": est,
                    "force_p95_g": fs["p95"],
                    "moment_p95_mNm": ms["p95"],
                    "n": len(e),
                    "force_g": fs,
                    "moment_mNm": ms,
                    "twist_valid_fraction": None
                    if math.isnan(ge["valid_fraction"])
                    else ge["valid_fraction"],
                    # the poses whose eq. (17) is well conditioned (the first-order part's
                    # WELL_CONDITIONED), and the twist model's converged loads
                    "well_conditioned": _subset(e, ge["condition"] <= WELL_CONDITIONED, o),
                    "twist_valid": None if est != "twist" else _subset(e, ge["valid"], o),
                    "calibrated_at_gf": g["calibrated_at_gf"],
                    "failures": list(g["failures"]),
                }
            )
    return {
        "bench": bench_rows,
        "grid": grid_rows,
        "timing_s": dict(timing),
        "_raw": {"bench": bench, "grid": grid},
    }
