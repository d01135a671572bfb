"""Experiment I: the calibration-weight bench run (``continuum-wrench bench run``).

For each configuration of the plan: move there (the service's planned move), settle, tare
(the no-load estimate over a window), then for each load: apply it (on a simulated rig
through ``backend.simulator.set_loads``; on a real rig the operator is asked to hang it
and press Enter), settle (a minimum time, then until two short windows agree; on a
simulated rig first until the samples show what the simulator's load cells read), average
the sensed wrench over a window and record. Sensed =
loaded-window mean estimate - tare-window mean estimate. Applied = the simulator's truth
wrench on a simulated rig; on a real rig m g along the load direction at the probe tip, its
moment about the end-disk centre from the model's tip pose at the measured configuration.

The plan (TOML, units in key names; the default is the paper's Table III experiment)::

    [bench]
    probe_length_m = 0.025
    loads_g = [15.0, 25.0, 35.0, 45.0]
    direction = [0.0, 0.0, -1.0]   # pull direction in {b1}; or pulley_m = [x, y, z]
    move_duration_s = 3.0          # optional: default the fastest within the limits
    settle_s = 0.5                 # after a move
    load_settle_s = 0.3            # after a load is applied
    window_s = 0.5                 # averaging window (counted in samples at 1 kHz)
    reseat_deg = 1.0               # before every window: bend by this much and come back
    reseat_duration_s = 0.3        # each half of that move (0 deg: no reseat)

    [[config]]
    name = "C1"
    psi_deg = [60.0, -45.0, 30.0, 0.0, 10.0, 150.0]

Outputs in the output directory: ``results.csv`` (the contract columns of
``experiments.report``), ``steps.csv`` (per load: the tare and load window means of
actuator positions and raw counts, and the applied wrench in SI: what ``calibrate``
fits), ``report.md``, ``sensed_vs_applied.png``, ``error_histogram.png`` and
``bench.mcap`` (the whole run, with a ``BENCH_STEP`` event per load carrying the step's
data, so ``calibrate --from bench.mcap`` works from the recording alone).
"""

from __future__ import annotations

import asyncio
import csv
import io
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.constants import G0
from continuum_wrench.errors import BadValueError
from continuum_wrench.estimation.calibration import BenchSample
from continuum_wrench.experiments.report import (
    ResultRow,
    error_stats,
    report_markdown,
    results_csv,
)
from continuum_wrench.experiments.session import (
    ExperimentOptions,
    Session,
    SessionOptions,
    Window,
)
from continuum_wrench.progress import Progress

__all__ = [
    "DEFAULT_PLAN_TOML",
    "BenchOptions",
    "BenchPlan",
    "load_plan",
    "parse_plan",
    "run_bench",
    "run_bench_sync",
    "steps_csv",
]

DEFAULT_PLAN_TOML = """\
# The paper's Experiment I (Xu & Simaan 2010, Table III): three configurations,
# calibration weights of 15-45 g at the tip of a 25 mm probe, hanging (direction -z),
# and sideways over a pulley at C1 and C2.
[bench]
probe_length_m = 0.025
loads_g = [15.0, 25.0, 35.0, 45.0]
direction = [0.0, 0.0, -1.0]
move_duration_s = 3.0
settle_s = 0.5
load_settle_s = 0.3
window_s = 0.5

[[config]]
name = "C1"
psi_deg = [60.0, -45.0, 30.0, 0.0, 10.0, 150.0]

[[config]]
name = "C2"
psi_deg = [50.0, 90.0, 75.0, 30.0, 10.0, 60.0]

# sideways loads over a pulley (horizontal pulls) at C1 and C2: they twist the segments,
# so that a calibration sees the torsional stiffness (issue 15); C3 stays held out (a
# second direction at each pose, C1 -x and C2 -y, raised the twist estimator's held-out
# C3 force std on the hole_fit 1 truth from 0.42 to 0.93 g)
[[config]]
name = "C1s"
psi_deg = [60.0, -45.0, 30.0, 0.0, 10.0, 150.0]
direction = [0.0, 1.0, 0.0]

[[config]]
name = "C2s"
psi_deg = [50.0, 90.0, 75.0, 30.0, 10.0, 60.0]
direction = [1.0, 0.0, 0.0]

[[config]]
name = "C3"
psi_deg = [60.0, -150.0, 60.0, 45.0, 10.0, 60.0]
"""

#: The simulated rig of a bench run when no scenario is given: the board's own defaults,
#: the same as every other command's (100 counts/N: +-20 N, enough for the 11 N the Table
#: III configurations need in a backbone on the simulated truth robot). The run is on the
#: virtual clock (experiments.session), so the board's 50 ms host watchdog needs no relief.
DEFAULT_SIM_SCENARIO: dict[str, Any] = {}

_BENCH_OPT = (
    "probe_length_m",
    "loads_g",
    "direction",
    "pulley_m",
    "move_duration_s",
    "settle_s",
    "load_settle_s",
    "window_s",
    "sample_rate_hz",
    "reseat_deg",
    "reseat_duration_s",
)
_CONFIG_KEYS = ("name", "psi_deg")
_CONFIG_OPT = ("loads_g", "direction", "pulley_m")


@dataclass(frozen=True)
class BenchConfig:
    """One configuration of the plan and its loads."""

    name: str
    psi_deg: tuple[float, ...]
    loads_g: tuple[float, ...]
    direction: tuple[float, float, float] | None  # None: follows from the pulley
    pulley_m: tuple[float, float, float] | None


@dataclass(frozen=True)
class BenchPlan:
    """A bench plan (see the module doc)."""

    configs: tuple[BenchConfig, ...]
    probe_length_m: float = 0.025
    move_duration_s: float | None = None
    settle_s: float = 0.5
    load_settle_s: float = 0.3
    window_s: float = 0.5
    sample_rate_hz: float = 1000.0
    text: str = ""
    reseat_deg: float = 1.0
    reseat_duration_s: float = 0.3

    def samples(self, seconds: float) -> int:
        return max(1, round(seconds * self.sample_rate_hz))


def _loads(table: Mapping[str, Any], where: str, default: tuple[float, ...]) -> tuple[float, ...]:
    if "loads_g" not in table:
        return default
    v = table["loads_g"]
    if not isinstance(v, list) or not v:
        raise BadValueError(f"{where}.loads_g must be a non-empty list of masses in grams")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float) or not 0 < x <= 5000:
            raise BadValueError(f"{where}.loads_g[{i}] = {x!r} must be a mass in (0, 5000] g")
        out.append(float(x))
    return tuple(out)


def _direction(
    table: Mapping[str, Any], where: str, default: Any
) -> tuple[tuple[float, float, float] | None, tuple[float, float, float] | None]:
    if "direction" in table and "pulley_m" in table:
        raise BadValueError(f"{where}: give direction or pulley_m, not both")
    if "pulley_m" in table:
        return None, schema.vector(table, "pulley_m", where, 3, (0.0, 0.0, 0.0))  # type: ignore[return-value]
    if "direction" in table:
        d = np.asarray(schema.vector(table, "direction", where, 3, (0.0, 0.0, -1.0)))
        norm = float(np.linalg.norm(d))
        if norm == 0.0:
            raise BadValueError(f"{where}.direction must be a non-zero vector")
        return tuple((d / norm).tolist()), None  # type: ignore[return-value]
    return default


def parse_plan(data: Mapping[str, Any], source: str = "bench plan", text: str = "") -> BenchPlan:
    """A plan from parsed TOML; unknown keys and bad values are rejected by name."""
    schema.check_keys(data, source, ("config",), ("bench",))
    b = data.get("bench", {})
    where = f"{source} [bench]"
    schema.check_keys(b, where, (), _BENCH_OPT)
    probe = schema.number(b, "probe_length_m", where, default=0.025, lo=0.0, hi=1.0)
    loads = _loads(b, where, (15.0, 25.0, 35.0, 45.0))
    direction = _direction(b, where, ((0.0, 0.0, -1.0), None))
    move = schema.number(b, "move_duration_s", where, default=-1.0, lo=-1.0, hi=600.0)
    settle = schema.number(b, "settle_s", where, default=0.5, lo=0.0, hi=600.0)
    lsettle = schema.number(b, "load_settle_s", where, default=0.3, lo=0.0, hi=600.0)
    window = schema.number(b, "window_s", where, default=0.5, lo=0.001, hi=600.0)
    rate = schema.number(b, "sample_rate_hz", where, default=1000.0, lo=1.0, hi=1e5)
    reseat = schema.number(b, "reseat_deg", where, default=1.0, lo=0.0, hi=10.0)
    reseat_s = schema.number(
        b, "reseat_duration_s", where, default=0.3, lo=0.0, hi=60.0, lo_open=True
    )
    raw = data["config"]
    if not isinstance(raw, list) or not raw:
        raise BadValueError(f"{source}: [[config]] must be a non-empty array of tables")
    configs = []
    names: set[str] = set()
    for i, t in enumerate(raw):
        cw = f"{source} [[config]] #{i + 1}"
        schema.check_keys(t, cw, _CONFIG_KEYS, _CONFIG_OPT)
        name = schema.string(t, "name", cw, "")
        if not name or "," in name or name in names:
            raise BadValueError(f"{cw}.name must be a unique non-empty label without commas")
        names.add(name)
        psi = t["psi_deg"]
        if not isinstance(psi, list) or not psi or len(psi) % 2:
            raise BadValueError(f"{cw}.psi_deg must be a list of 2n angles in degrees")
        psi_t = schema.vector(t, "psi_deg", cw, len(psi), ())
        d, p = _direction(t, cw, direction)
        configs.append(BenchConfig(name, psi_t, _loads(t, cw, loads), d, p))
    return BenchPlan(
        tuple(configs),
        probe,
        None if move < 0 else move,
        settle,
        lsettle,
        window,
        rate,
        text,
        reseat,
        reseat_s,
    )


def load_plan(path: str | Path | None) -> BenchPlan:
    """The plan at ``path``, or the paper's default plan (:data:`DEFAULT_PLAN_TOML`)."""
    return schema.load_document(path, "bench plan", DEFAULT_PLAN_TOML, parse_plan)


@dataclass(kw_only=True)
class BenchOptions(ExperimentOptions):
    """``bench run`` arguments (``plan`` may be given first, by position)."""

    plan: BenchPlan = field(kw_only=False)
    out_dir: Path = Path("bench")
    force_calibration: bool = False  # apply one fitted for another robot or board
    prompt: Any = None  # real rig: callable(text) -> None that waits for the operator
    backend_options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Step:
    sample: BenchSample
    row: ResultRow
    applied_source: str
    tare: Window
    load: Window


def _sim(o: BenchOptions) -> bool:
    from continuum_wrench.experiments.session import is_simulated

    return is_simulated(o.backend_url)


def _applied_model(
    model: Any, win: Window, mass_g: float, direction: np.ndarray, probe: float
) -> np.ndarray:
    """m g along ``direction`` at the probe tip; moment about the end-disk centre (model)."""
    rot, _ = model.tip_pose(win.psi)
    force = mass_g * 1e-3 * G0 * direction
    return np.concatenate([force, np.cross(probe * rot[:, 2], force)])


def _load_direction(model: Any, cfg: BenchConfig, psi: np.ndarray, probe: float) -> np.ndarray:
    if cfg.direction is not None:
        return np.asarray(cfg.direction, float)
    rot, pos = model.tip_pose(psi)
    tip = pos + probe * rot[:, 2]
    d = np.asarray(cfg.pulley_m, float) - tip
    norm = float(np.linalg.norm(d))
    if norm < 1e-6:
        raise BadValueError(f"config {cfg.name}: the pulley is at the probe tip")
    return d / norm


def _wrench_units(w: np.ndarray) -> tuple[float, ...]:
    """SI wrench -> (g, g, g, mN m, mN m, mN m)."""
    return tuple((np.asarray(w[:3]) / G0 * 1e3).tolist() + (np.asarray(w[3:]) * 1e3).tolist())


def _operator_prompt(text: str) -> None:
    sys.stderr.write("\n" + text + " Press Enter when done. ")
    sys.stderr.flush()
    sys.stdin.readline()


async def _reseat(session: Session, model: Any, psi: np.ndarray, plan: BenchPlan) -> None:
    """Bend every segment by ``reseat_deg`` and come back, then settle.

    Backbone friction makes each load-cell reading depend on how the robot came to rest
    (stiction holds whatever the reading was when the backbone stopped). Arriving at the
    configuration along the same short path before the tare window and before every load
    window leaves every backbone in the same friction state, sliding the same way, so the
    friction offset is the same in both windows and cancels in sensed = load - tare, as a
    bench operator cancels hysteresis by always approaching from one side.
    """
    if plan.reseat_deg <= 0.0:
        return
    step = np.zeros_like(psi)
    step[0::2] = math.radians(plan.reseat_deg)
    away = psi + step
    limits = np.array([seg.bend_limit_rad for seg in model.segments])
    if np.any(away[0::2] > limits):
        away = psi - step  # near a bend limit: come from the other side (the same every time)
    await session.move_to(away, plan.reseat_duration_s)
    await session.move_to(psi, plan.reseat_duration_s)
    await session.wait_samples(plan.samples(plan.settle_s))


async def run_bench(o: BenchOptions) -> dict[str, Any]:
    """Run the plan; write the outputs into ``o.out_dir``; return a summary."""
    plan = o.plan
    out = Path(o.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mcap = out / "bench.mcap"
    sopts = SessionOptions(
        backend_url=o.backend_url,
        config_path=o.config_path,
        calibration_path=o.calibration_path,
        estimator=o.estimator,
        force_calibration=o.force_calibration,
        record_path=mcap,
        scenario=o.scenario if o.scenario is not None or not _sim(o) else DEFAULT_SIM_SCENARIO,
        enable_motion=o.enable_motion,
        attachments={"bench_plan.toml": plan.text or DEFAULT_PLAN_TOML},
        run_params={"experiment": "bench"},
        backend_options=o.backend_options,
    )
    session = Session(sopts)
    prompt = o.prompt or _operator_prompt
    total = sum(len(c.loads_g) for c in plan.configs)
    steps: list[_Step] = []
    bar = Progress("bench", total, unit="loads", quiet=not o.progress)
    async with session, bar:
        model = session.model
        for ci, cfg in enumerate(plan.configs):
            psi = np.radians(np.asarray(cfg.psi_deg, float))
            if psi.size != 2 * model.n_segments:
                raise BadValueError(
                    f"config {cfg.name}: psi_deg has {psi.size} values, the robot needs "
                    f"{2 * model.n_segments}"
                )
            model.check_psi(psi)
            bar.note(f"config {cfg.name} ({ci + 1}/{len(plan.configs)}) moving")
            session.event("BENCH_MOVE", f"config {cfg.name}: psi = {list(cfg.psi_deg)} deg")
            if session.simulated:
                session.set_loads([])
            await session.move_to(psi, plan.move_duration_s)
            await session.wait_samples(plan.samples(plan.settle_s))
            await _reseat(session, model, psi, plan)
            steady = await session.wait_steady()
            bias = session.sim_force_bias(steady)
            tare = await session.window(plan.samples(plan.window_s))
            session.event(
                "BENCH_TARE",
                f"config {cfg.name}: no-load estimate {np.round(tare.wrench, 6).tolist()}",
            )
            for mass in cfg.loads_g:
                direction = _load_direction(model, cfg, tare.psi, plan.probe_length_m)
                bar.note(f"config {cfg.name} ({ci + 1}/{len(plan.configs)}) load {mass:g} g")
                if session.simulated:
                    session.set_loads(
                        [
                            {
                                "kind": "weight",
                                "mass_g": mass,
                                "direction": direction.tolist(),
                                "probe_length_m": plan.probe_length_m,
                            }
                        ]
                    )
                else:
                    with bar.paused():
                        await asyncio.to_thread(
                            prompt,
                            f"config {cfg.name}: hang {mass:g} g, pulling along "
                            f"{np.round(direction, 3).tolist()} (base frame).",
                        )
                session.event("BENCH_LOAD", f"config {cfg.name}: {mass:g} g applied")
                await session.wait_sim_follow(bias)
                await session.wait_samples(plan.samples(plan.load_settle_s))
                await _reseat(session, model, psi, plan)
                await session.wait_steady()
                win = await session.window(plan.samples(plan.window_s))
                sensed = win.wrench - tare.wrench
                if win.truth_wrench is not None:
                    applied = win.truth_wrench - (
                        tare.truth_wrench if tare.truth_wrench is not None else 0.0
                    )
                    source = "truth"
                else:
                    applied = _applied_model(model, win, mass, direction, plan.probe_length_m)
                    source = "model"
                sample = BenchSample(
                    cfg.name,
                    mass,
                    tare.positions_m,
                    tare.counts,
                    win.positions_m,
                    win.counts,
                    applied,
                )
                row = ResultRow(cfg.name, mass, _wrench_units(applied), _wrench_units(sensed))  # type: ignore[arg-type]
                steps.append(_Step(sample, row, source, tare, win))
                bar.update(len(steps))
                session.event("BENCH_STEP", json.dumps(_step_record(steps[-1])))
            if session.simulated:
                session.set_loads([])
            else:
                with bar.paused():
                    await asyncio.to_thread(prompt, f"config {cfg.name} done: remove the weight.")
        session.event("BENCH_DONE", f"{len(steps)} loads in {len(plan.configs)} configurations")
    return write_outputs(o, session, steps)


def _step_record(step: _Step) -> dict[str, Any]:
    s = step.sample
    return {
        "config": s.config,
        "load_g": s.load_g,
        "positions_tare_m": np.asarray(s.positions_tare_m).tolist(),
        "counts_tare": np.asarray(s.counts_tare).tolist(),
        "positions_load_m": np.asarray(s.positions_load_m).tolist(),
        "counts_load": np.asarray(s.counts_load).tolist(),
        "applied_wrench": np.asarray(s.applied_wrench).tolist(),
        "applied_source": step.applied_source,
        "tare_window_ns": [step.tare.start_ns, step.tare.end_ns],
        "load_window_ns": [step.load.start_ns, step.load.end_ns],
    }


def steps_csv(samples: Sequence[BenchSample], sources: Sequence[str] | None = None) -> str:
    """CSV of the bench samples (one row per load; SI) as ``calibrate`` reads them."""
    n = len(np.asarray(samples[0].counts_tare)) if samples else 0
    header = ["config", "load_g", "applied_source"]
    for pre in ("q_tare_m", "counts_tare", "q_load_m", "counts_load"):
        header += [f"{pre}_{i + 1}" for i in range(n)]
    header += ["fx_applied_n", "fy_applied_n", "fz_applied_n"]
    header += ["mx_applied_nm", "my_applied_nm", "mz_applied_nm"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for k, s in enumerate(samples):
        src = sources[k] if sources else ""
        vals = [
            *np.asarray(s.positions_tare_m),
            *np.asarray(s.counts_tare),
            *np.asarray(s.positions_load_m),
            *np.asarray(s.counts_load),
            *np.asarray(s.applied_wrench),
        ]
        w.writerow([s.config, repr(float(s.load_g)), src, *(repr(float(v)) for v in vals)])
    return buf.getvalue()


def write_outputs(o: BenchOptions, session: Session, steps: Sequence[_Step]) -> dict[str, Any]:
    """results.csv, steps.csv, report.md and the plots; returns the summary."""
    out = Path(o.out_dir)
    rows = [s.row for s in steps]
    files = ["bench.mcap"]
    (out / "results.csv").write_text(results_csv(rows), encoding="utf-8")
    (out / "steps.csv").write_text(
        steps_csv([s.sample for s in steps], [s.applied_source for s in steps]), encoding="utf-8"
    )
    files += ["results.csv", "steps.csv"]
    stats = error_stats(rows)
    chi = {s.row.config: s.tare.chi for s in steps}
    kin = session.calibration.kinematics
    notes = [
        f"Backend `{o.backend_url}`; robot `{o.config_path or 'reference (Table II)'}`; "
        f"calibration `{o.calibration_path or 'default (nominal)'}`"
        + (
            f" with kinematic corrections kappa = {list(kin.kappa)}, theta_c = "
            f"{[round(math.degrees(t), 4) for t in kin.theta_c_rad]} deg ({kin.correction_shape})."
            if kin
            else " (ideal kinematics)."
        ),
        "Applied wrench: "
        + (
            "the simulator's truth."
            if steps and steps[0].applied_source == "truth"
            else "m g along the load direction at the probe tip (model tip pose)."
        ),
        "Sensed = loaded-window mean estimate - tare-window mean estimate. "
        + "chi (eq. 23) per configuration: "
        + ", ".join(f"{k} {v:.3f}" for k, v in chi.items()),
    ]
    (out / "report.md").write_text(
        report_markdown(
            rows, stats, configs_deg={c.name: c.psi_deg for c in o.plan.configs}, notes=notes
        ),
        encoding="utf-8",
    )
    files.append("report.md")
    if o.plots:
        from continuum_wrench.experiments.figures import (
            plot_error_histogram,
            plot_sensed_vs_applied,
        )

        plot_sensed_vs_applied(rows, out / "sensed_vs_applied.png")
        plot_error_histogram(rows, out / "error_histogram.png")
        files += ["sensed_vs_applied.png", "error_histogram.png"]
    return {"stats": stats, "files": files, "out": str(out), "chi": chi}


def run_bench_sync(o: BenchOptions) -> dict[str, Any]:
    """:func:`run_bench` in a fresh event loop (the CLI)."""
    return asyncio.run(run_bench(o))
