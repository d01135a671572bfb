"""Experiment II: palpation stiffness map (``continuum-wrench palpate``).

The plan gives the tissue's registered pose and size (the paper's 50 x 40 x 16 mm prostate
model; ``sim_backend.tissue`` describes the geometry) and a grid of palpation points on
its upper surface. Planning (pure, before anything moves): each point's surface position
p_i and outward normal n_i; inverse kinematics (``estimation.ik``, 5-DOF: probe tip
position and probe axis along -n_i) for a standoff pose S_i = p_i + standoff n_i and for
the end of the approach p_i - approach_limit n_i (points without a solution are reported
unreachable and skipped); between consecutive points a tip path S_i -> R_i -> R_i+1 ->
S_i+1 (R = p + retract n) smoothed with the continuous-curvature Bezier method
(``estimation.path_smoothing``, curvature bound from the plan) and solved by IK along it.

Execution (the acquisition service, ``experiments.session``): at each point tare at the
standoff pose, approach along the normal (the service's per-cycle controller hook streams
the setpoints) until the sensed normal force exceeds the contact threshold, take a window
there, probe ``depth_m`` further (0.5 mm, the paper's depth), take a window, then
stiffness = (normal force at depth - normal force at contact) / depth; retract to the
standoff pose and follow the smoothed path to the next point.

Outputs: ``stiffness_map.csv`` and ``stiffness_map.png`` (over the dome's footprint),
``chi_map.png`` (the performance index, eq. 23, at every point, as the paper's Fig. 3),
``palpation.json`` (the detected high-stiffness region against the true nodule when the
plan carries it), ``palpation.mcap``.

Plan (TOML, units in key names)::

    [palpation]
    probe_length_m = 0.025
    depth_m = 0.0005
    standoff_m = 0.004
    approach_limit_m = 0.006      # give up beyond the nominal surface by this much
    retract_m = 0.008
    approach_speed_m_s = 0.003
    path_speed_m_s = 0.01
    contact_force_g = 2.0
    curvature_max_1_m = 1000.0    # path smoothing bound (1 / minimum radius)
    path_step_m = 0.001
    grid = [5, 4]                 # points along the footprint's x and y, or
    grid_fraction = 0.4           # (of the semi-axes covered by the grid)
    points_m = [[x, y], ...]      # explicit footprint points (tissue frame)
    settle_s = 0.2
    window_s = 0.2

    [tissue]                      # as sim_backend.tissue's [[load]] kind = "tissue"
    center_m = [...]
    axis = [...]
    ...
"""

from __future__ import annotations

import asyncio
import csv
import io
import json
import math
import sys
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.constants import G0
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.errors import BadValueError, ConfigError
from continuum_wrench.estimation.ik import probe_pose, solve_probe_ik
from continuum_wrench.estimation.path_smoothing import smooth_path
from continuum_wrench.experiments.session import Session, SessionOptions, progress_line
from continuum_wrench.sim_backend.tissue import TISSUE_KEYS, Tissue

__all__ = [
    "DEFAULT_SCAN_TOML",
    "PalpationOptions",
    "PalpationPlan",
    "load_scan_plan",
    "plan_scan",
    "run_palpation",
    "run_palpation_sync",
]

DEFAULT_SCAN_TOML = """\
# Experiment II (Xu & Simaan 2010): palpation of a 50 x 40 x 16 mm prostate model at 0.5 mm
# depth. The dome is placed where the probe of the Table II robot at
# psi = [50, 0, 50, 90, 50, 180] deg meets its apex along the dome axis.
[palpation]
probe_length_m = 0.025
depth_m = 0.0005
standoff_m = 0.004
approach_limit_m = 0.006
retract_m = 0.008
approach_speed_m_s = 0.003
path_speed_m_s = 0.01
contact_force_g = 2.0
curvature_max_1_m = 1000.0
path_step_m = 0.001
# a 5 x 3 grid over the lobe the robot reaches with the probe along the normal
# (`palpate --dry-run` with grid = [nx, ny] shows the reachable part of the dome)
points_m = [
    [-0.01, -0.008],
    [-0.01, -0.0055],
    [-0.01, -0.003],
    [-0.005, -0.003],
    [-0.005, -0.0055],
    [-0.005, -0.008],
    [0.0, -0.008],
    [0.0, -0.0055],
    [0.0, -0.003],
    [0.005, -0.003],
    [0.005, -0.0055],
    [0.005, -0.008],
    [0.01, -0.008],
    [0.01, -0.0055],
    [0.01, -0.003],
]
settle_s = 0.2
window_s = 0.2

[tissue]
center_m = [0.0415, -0.0518, 0.1332]
axis = [0.1152, 0.4924, -0.8627]
x_axis = [0.0, 1.0, 0.0]
size_m = [0.050, 0.040, 0.016]
stiffness_n_m = 150.0
nodule_center_m = [0.005, -0.006]
nodule_radius_m = 0.004
nodule_stiffness_n_m = 300.0
"""

_PALP_OPT = (
    "probe_length_m",
    "depth_m",
    "standoff_m",
    "approach_limit_m",
    "retract_m",
    "approach_speed_m_s",
    "path_speed_m_s",
    "contact_force_g",
    "curvature_max_1_m",
    "path_step_m",
    "grid",
    "grid_fraction",
    "points_m",
    "settle_s",
    "window_s",
    "move_duration_s",
)


@dataclass(frozen=True)
class PalpationPlan:
    """A scan plan (see the module doc; SI)."""

    tissue: Tissue
    tissue_table: Mapping[str, Any]
    points_xy_m: np.ndarray  # (m, 2) footprint points in the tissue frame, in scan order
    probe_length_m: float = 0.025
    depth_m: float = 0.5e-3
    standoff_m: float = 4e-3
    approach_limit_m: float = 6e-3
    retract_m: float = 8e-3
    approach_speed_m_s: float = 3e-3
    path_speed_m_s: float = 0.01
    contact_force_n: float = 2.0e-3 * G0
    curvature_max_1_m: float = 1000.0
    path_step_m: float = 1e-3
    settle_s: float = 0.2
    window_s: float = 0.2
    move_duration_s: float = 0.6
    text: str = ""

    def samples(self, seconds: float) -> int:
        return max(1, round(seconds * 1000.0))


def _grid(tissue: Tissue, nx: int, ny: int, frac: float) -> np.ndarray:
    a, b, _ = tissue.semi_axes_m
    xs = np.linspace(-frac * a, frac * a, nx) if nx > 1 else np.zeros(1)
    ys = np.linspace(-frac * b, frac * b, ny) if ny > 1 else np.zeros(1)
    pts = []
    for i, x in enumerate(xs):  # serpentine order: short moves between points
        col = ys if i % 2 == 0 else ys[::-1]
        pts += [(x, y) for y in col if (x / a) ** 2 + (y / b) ** 2 < 0.95]
    return np.array(pts, float)


def parse_scan_plan(
    data: Mapping[str, Any], source: str = "scan plan", text: str = ""
) -> PalpationPlan:
    """A plan from parsed TOML; unknown keys and bad values are rejected by name."""
    schema.check_keys(data, source, ("tissue",), ("palpation",))
    p = data.get("palpation", {})
    where = f"{source} [palpation]"
    schema.check_keys(p, where, (), _PALP_OPT)
    twhere = f"{source} [tissue]"
    schema.check_keys(data["tissue"], twhere, (), TISSUE_KEYS)
    tissue = Tissue.from_table(data["tissue"], twhere)

    def num(key: str, default: float, lo: float, hi: float) -> float:
        return schema.number(p, key, where, default=default, lo=lo, hi=hi, lo_open=lo == 0.0)

    if "points_m" in p:
        raw = p["points_m"]
        if not isinstance(raw, list) or not raw:
            raise BadValueError(f"{where}.points_m must be a list of [x, y] footprint points")
        pts = np.array(
            [
                schema.vector({"p": v}, "p", f"{where}.points_m[{i}]", 2, ())
                for i, v in enumerate(raw)
            ]
        )
        a, b, _ = tissue.semi_axes_m
        out = (pts[:, 0] / a) ** 2 + (pts[:, 1] / b) ** 2 >= 0.95
        if np.any(out):
            raise BadValueError(f"{where}.points_m[{int(np.argmax(out))}] is off the dome")
    else:
        g = p.get("grid", [5, 4])
        if (
            not isinstance(g, list)
            or len(g) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 50 for v in g)
        ):
            raise BadValueError(f"{where}.grid must be [nx, ny], integers in [1, 50]")
        frac = num("grid_fraction", 0.4, 0.0, 0.95)
        pts = _grid(tissue, g[0], g[1], frac)
    return PalpationPlan(
        tissue=tissue,
        tissue_table=dict(data["tissue"]),
        points_xy_m=pts,
        probe_length_m=num("probe_length_m", 0.025, 0.0, 1.0),
        depth_m=num("depth_m", 0.5e-3, 0.0, 0.01),
        standoff_m=num("standoff_m", 4e-3, 0.0, 0.05),
        approach_limit_m=num("approach_limit_m", 6e-3, 0.0, 0.02),
        retract_m=num("retract_m", 8e-3, 0.0, 0.05),
        approach_speed_m_s=num("approach_speed_m_s", 3e-3, 0.0, 0.05),
        path_speed_m_s=num("path_speed_m_s", 0.01, 0.0, 0.2),
        contact_force_n=num("contact_force_g", 2.0, 0.0, 1000.0) * 1e-3 * G0,
        curvature_max_1_m=num("curvature_max_1_m", 1000.0, 0.0, 1e5),
        path_step_m=num("path_step_m", 1e-3, 0.0, 0.05),
        settle_s=schema.number(p, "settle_s", where, default=0.2, lo=0.0, hi=60.0),
        window_s=num("window_s", 0.2, 0.0, 60.0),
        move_duration_s=num("move_duration_s", 0.6, 0.0, 60.0),
        text=text,
    )


def load_scan_plan(path: str | Path | None) -> PalpationPlan:
    """The plan at ``path`` or the default (:data:`DEFAULT_SCAN_TOML`)."""
    if path is None:
        return parse_scan_plan(
            tomllib.loads(DEFAULT_SCAN_TOML), "default scan plan", DEFAULT_SCAN_TOML
        )
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read scan plan {path}: {exc}") from exc
    data = schema.loads_toml(text, f"scan plan {path}")
    return parse_scan_plan(data, f"scan plan {path}", text)


# ---------------------------------------------------------------------- planning (pure)
@dataclass
class PointPlan:
    """What planning found for one palpation point."""

    index: int
    xy_m: np.ndarray  # footprint (tissue frame)
    surface_m: np.ndarray  # {b1}
    normal: np.ndarray  # outward, {b1}
    reachable: bool
    reason: str = ""
    psi_standoff: np.ndarray | None = None
    psi_far: np.ndarray | None = None
    path_psi: list[np.ndarray] = field(default_factory=list)  # from the previous point
    path_length_m: float = 0.0
    path_feasible: bool = True  # the curvature bound was met at every corner
    path_kappa_max: float = 0.0


def _ik(
    model: Any, plan: PalpationPlan, tip: np.ndarray, axis: np.ndarray, psi0: np.ndarray
) -> Any:
    return solve_probe_ik(
        model, tip, axis, plan.probe_length_m, psi0, position_tol_m=2e-6, restarts=2,
        max_iterations=150,
    )  # fmt: skip


def plan_scan(model: Any, plan: PalpationPlan, psi_start: np.ndarray) -> list[PointPlan]:
    """IK for every point (standoff, approach end) and smoothed paths between them (pure)."""
    pts, normals = plan.tissue.surface_point(plan.points_xy_m)
    pts, normals = np.atleast_2d(pts), np.atleast_2d(normals)
    out: list[PointPlan] = []
    psi = np.asarray(psi_start, float)
    prev: PointPlan | None = None
    for i, (xy, p, n) in enumerate(zip(plan.points_xy_m, pts, normals, strict=True)):
        pp = PointPlan(i, xy, p, n, False)
        r1 = _ik(model, plan, p + plan.standoff_m * n, -n, psi)
        r2 = _ik(model, plan, p - plan.approach_limit_m * n, -n, r1.psi) if r1.converged else r1
        if not (r1.converged and r2.converged):
            pp.reason = (r1 if not r1.converged else r2).reason
            out.append(pp)
            continue
        pp.reachable, pp.psi_standoff, pp.psi_far = True, r1.psi, r2.psi
        if prev is not None:
            _plan_path(model, plan, prev, pp)
        psi, prev = r1.psi, pp
        out.append(pp)
    return out


def _plan_path(model: Any, plan: PalpationPlan, a: PointPlan, b: PointPlan) -> None:
    """Tip path S_a -> R_a -> R_b -> S_b, smoothed (curvature bound) and solved by IK."""
    way = np.array(
        [
            a.surface_m + plan.standoff_m * a.normal,
            a.surface_m + plan.retract_m * a.normal,
            b.surface_m + plan.retract_m * b.normal,
            b.surface_m + plan.standoff_m * b.normal,
        ]
    )
    keep = [0] + [k for k in range(1, 4) if np.linalg.norm(way[k] - way[k - 1]) > 1e-6]
    way = way[keep]
    if len(way) < 2:
        return
    path = smooth_path(way, plan.curvature_max_1_m)
    b.path_feasible = path.feasible
    b.path_length_m = path.length
    pts, s, kap = path.sample(plan.path_step_m)
    b.path_kappa_max = float(np.max(kap))
    frac = s / s[-1] if s[-1] > 0 else np.zeros_like(s)
    psi = a.psi_standoff
    assert psi is not None
    seq: list[np.ndarray] = []
    for pt, f in zip(pts[1:-1], frac[1:-1], strict=True):
        axis = -((1 - f) * a.normal + f * b.normal)
        r = _ik(model, plan, pt, axis, psi)
        if not r.converged:
            seq = []  # fall back to a configuration-space move
            break
        psi = r.psi
        seq.append(psi)
    if seq:
        assert b.psi_standoff is not None
        seq.append(b.psi_standoff)
    b.path_psi = seq


# ---------------------------------------------------------------------- execution
class _Stream:
    """Controller: streams joint setpoints along waypoints (quintic timing), optional stop."""

    def __init__(
        self,
        q_path: np.ndarray,
        duration_s: float,
        start_q: np.ndarray,
        stop: Any = None,
    ) -> None:
        self.q = np.asarray(q_path, float)
        self.offset = np.asarray(start_q, float) - self.q[0]
        self.duration_ns = max(int(duration_s * 1e9), 1)
        self.t0: int | None = None
        self.stop = stop
        self.done = False
        self.stopped = False
        self.hold: np.ndarray | None = None
        #: the last setpoint sent: a stop holds there (the measured positions lag the
        #: commands, and jumping back to them would break the acceleration limit)
        self.last_q = np.asarray(start_q, float).copy()
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.q, axis=0), axis=1))])
        self.s = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(s))

    #: with a stop condition, keep watching it this long after the last setpoint (the
    #: samples, and so the contact, can lag the commands on a loaded machine)
    grace_ns = 1_500_000_000

    def step(self, inp: ControlInput) -> ControlOutput:
        if self.done:
            return ControlOutput(setpoints_m=self.hold)
        if self.t0 is None:
            self.t0 = inp.now_ns
        if self.hold is not None:  # path finished: watch the stop condition in the grace time
            if self.stop is not None and self.stop(inp):
                self.stopped = True
                self.done = True
            elif inp.now_ns - self.t0 > self.duration_ns + self.grace_ns:
                self.done = True
            return ControlOutput(setpoints_m=self.hold)
        tau = min(1.0, (inp.now_ns - self.t0) / self.duration_ns)
        u = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        q = np.array([np.interp(u, self.s, self.q[:, j]) for j in range(self.q.shape[1])])
        q = q + (1.0 - u) * self.offset
        if self.stop is not None and self.stop(inp):
            self.stopped = True
            self.hold = self.last_q.copy()
            self.done = True
            return ControlOutput(setpoints_m=self.hold)
        self.last_q = q
        if tau >= 1.0:
            self.hold = q
            self.done = self.stop is None
        return ControlOutput(setpoints_m=q)


@dataclass
class PalpationOptions:
    """``palpate`` arguments."""

    plan: PalpationPlan
    backend_url: str = "sim://"
    out_dir: Path = Path("palpation")
    config_path: Path | None = None
    calibration_path: Path | None = None
    scenario: str | Path | Mapping[str, Any] | None = None  # [plant]/[device] for sim
    enable_motion: bool = False
    progress: bool | None = None
    plots: bool = True
    start_psi_deg: Sequence[float] = (50.0, 0.0, 50.0, 90.0, 50.0, 180.0)
    dry_run: bool = False


@dataclass
class PointResult:
    plan: PointPlan
    contact: bool = False
    stiffness_n_m: float = math.nan
    normal_force_n: float = math.nan
    depth_m: float = math.nan
    chi: float = math.nan
    note: str = ""


async def _stream(
    session: Session, q_path: np.ndarray, duration_s: float, stop: Any = None
) -> _Stream:
    svc = session.service
    assert svc is not None and session.backend is not None
    # from the last accepted setpoints, not the (lagging) measured positions
    last = session.backend.last_setpoints_m
    start = np.asarray(last or session.backend.device.positions_m, float)
    ctrl = _Stream(q_path, duration_s, start, stop)
    svc.attach_controller(ctrl)
    try:
        while not ctrl.done:
            session._svc()  # raises if the loop stopped
            if svc.supervisor.holding:
                raise BadValueError(f"motion held ({', '.join(svc.supervisor.reasons)})")
            await asyncio.sleep(0.005)
        await session.wait_samples(5)
        await session.wait_arrived()  # the actuators lag the commands
    finally:
        svc.attach_controller(None)
    return ctrl


async def _palpate_point(session: Session, plan: PalpationPlan, pp: PointPlan) -> PointResult:
    model = session.model
    res = PointResult(pp)
    n = pp.normal
    assert pp.psi_standoff is not None and pp.psi_far is not None
    await session.wait_samples(plan.samples(plan.settle_s))
    tare = await session.window(plan.samples(plan.window_s))
    res.chi = tare.chi
    f_tare = tare.wrench[:3]
    recent: list[float] = []

    def touching(inp: ControlInput) -> bool:
        fn = float(np.dot(inp.estimate.force_n - f_tare, n))
        recent.append(fn)
        del recent[:-5]
        return len(recent) == 5 and min(recent) > plan.contact_force_n

    q_s = model.joint_values(pp.psi_standoff)
    q_f = model.joint_values(pp.psi_far)
    dist = plan.standoff_m + plan.approach_limit_m
    ctrl = await _stream(
        session, np.stack([q_s, q_f]), 1.875 * dist / plan.approach_speed_m_s, touching
    )
    if not ctrl.stopped:
        res.note = "no contact within the approach limit"
        await session.move_to(pp.psi_standoff, plan.move_duration_s)
        await session.wait_samples(plan.samples(plan.settle_s))
        return res
    res.contact = True
    await session.wait_samples(plan.samples(plan.settle_s))
    at_contact = await session.window(plan.samples(plan.window_s))
    tip_c, _ = probe_pose(model, at_contact.psi, plan.probe_length_m)
    r = await asyncio.to_thread(
        solve_probe_ik,
        model,
        tip_c - plan.depth_m * n,
        -n,
        plan.probe_length_m,
        at_contact.psi,
        position_tol_m=2e-7,
    )
    if not r.converged:
        res.note = "probe pose unreachable: " + r.reason
        return res
    await session.move_to(r.psi, plan.move_duration_s)
    await session.wait_samples(plan.samples(plan.settle_s))
    deep = await session.window(plan.samples(plan.window_s))
    tip_d, _ = probe_pose(model, deep.psi, plan.probe_length_m)
    depth = float(np.dot(tip_c - tip_d, n))
    dfn = float(np.dot(deep.wrench[:3] - at_contact.wrench[:3], n))
    res.depth_m, res.normal_force_n = depth, float(np.dot(deep.wrench[:3] - f_tare, n))
    res.stiffness_n_m = dfn / depth if depth > 0 else math.nan
    res.chi = deep.chi
    await session.move_to(pp.psi_standoff, plan.move_duration_s)
    await session.wait_samples(plan.samples(plan.settle_s))
    return res


async def run_palpation(o: PalpationOptions) -> dict[str, Any]:
    """Plan, palpate and write the outputs; returns the summary."""
    from continuum_wrench.experiments.bench import DEFAULT_SIM_SCENARIO
    from continuum_wrench.experiments.session import is_simulated

    plan = o.plan
    out = Path(o.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario: Any = o.scenario
    if is_simulated(o.backend_url):
        base: dict[str, Any] = dict(DEFAULT_SIM_SCENARIO)
        if isinstance(scenario, Mapping):
            base = dict(scenario)
        elif scenario is not None:
            from continuum_wrench.daq.runner import load_scenario_text

            base = schema.loads_toml(load_scenario_text(scenario)[1], f"scenario {scenario}")
        tissue_load = {"kind": "tissue", "probe_length_m": plan.probe_length_m}
        tissue_load.update(plan.tissue_table)
        loads = base.get("load", [])
        if not isinstance(loads, list):
            raise BadValueError(
                f"scenario {scenario}: [load] must be an array of tables ([[load]])"
            )
        scenario = {**base, "load": [*loads, tissue_load]}
    session = Session(
        SessionOptions(
            backend_url=o.backend_url,
            config_path=o.config_path,
            calibration_path=o.calibration_path,
            record_path=None if o.dry_run else out / "palpation.mcap",
            scenario=scenario,
            enable_motion=o.enable_motion,
            attachments={"scan_plan.toml": plan.text or DEFAULT_SCAN_TOML},
            run_params={"experiment": "palpation"},
        )
    )
    model = session.model
    start = np.radians(np.asarray(o.start_psi_deg, float))
    points = await asyncio.to_thread(plan_scan, model, plan, start)
    results = [PointResult(p, note=p.reason) for p in points]
    show = sys.stderr.isatty() if o.progress is None else o.progress
    if not o.dry_run and any(p.reachable for p in points):
        async with session:
            first = True
            for k, pp in enumerate(points):
                if not pp.reachable:
                    session.event("PALPATE_SKIP", f"point {k}: {pp.reason}", "warn")
                    continue
                progress_line(f"palpate: point {k + 1}/{len(points)}", show)
                if first or not pp.path_psi:
                    if not first:
                        session.event("PALPATE_PATH", f"point {k}: configuration-space move")
                    await session.move_to(pp.psi_standoff, None if first else 2.0)  # type: ignore[arg-type]
                    first = False
                else:
                    q_path = model.joint_values(np.array(pp.path_psi))
                    session.event(
                        "PALPATE_PATH",
                        f"point {k}: smoothed path {pp.path_length_m * 1e3:.1f} mm, max curvature "
                        f"{pp.path_kappa_max:.1f} 1/m (bound met: {pp.path_feasible})",
                    )
                    await _stream(
                        session, q_path, 1.875 * pp.path_length_m / plan.path_speed_m_s + 0.2
                    )
                results[k] = await _palpate_point(session, plan, pp)
                r = results[k]
                session.event(
                    "PALPATE_POINT",
                    json.dumps(
                        {
                            "point": k,
                            "xy_m": pp.xy_m.tolist(),
                            "contact": r.contact,
                            "stiffness_n_m": r.stiffness_n_m,
                            "depth_m": r.depth_m,
                            "chi": r.chi,
                        }
                    ),
                )
        progress_line("", show)
    return _write(o, plan, model, results)


def _detect(results: Sequence[PointResult]) -> dict[str, Any] | None:
    k = np.array([r.stiffness_n_m for r in results])
    ok = np.isfinite(k)
    if np.count_nonzero(ok) < 2:
        return None
    xy = np.array([r.plan.xy_m for r in results])
    kk, pts = k[ok], xy[ok]
    med, top = float(np.median(kk)), float(np.max(kk))
    thresh = med + 0.5 * (top - med)
    sel = kk >= thresh
    w = kk[sel] - med + 1e-12
    centre = (pts[sel] * w[:, None]).sum(axis=0) / w.sum()
    best = pts[int(np.argmax(kk))]
    return {
        "threshold_n_m": thresh,
        "points": int(sel.sum()),
        "centre_m": centre.tolist(),
        "max_point_m": best.tolist(),
        "max_stiffness_n_m": top,
        "median_stiffness_n_m": med,
    }


def _spacing(xy: np.ndarray) -> float:
    if len(xy) < 2:
        return 0.0
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    d[d == 0] = np.inf
    return float(np.min(d))


def _write(
    o: PalpationOptions, plan: PalpationPlan, model: Any, results: list[PointResult]
) -> dict[str, Any]:
    out = Path(o.out_dir)
    t = plan.tissue
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "point", "x_mm", "y_mm", "px_m", "py_m", "pz_m", "nx", "ny", "nz", "reachable",
            "contact", "stiffness_n_m", "normal_force_g", "depth_mm", "chi",
            "true_stiffness_n_m", "note",
        ]
    )  # fmt: skip
    for r in results:
        p = r.plan
        chi = r.chi
        if not math.isfinite(chi) and p.psi_standoff is not None:
            chi = float(model.performance_index(p.psi_standoff))
            r.chi = chi
        w.writerow(
            [
                p.index, f"{p.xy_m[0] * 1e3:.3f}", f"{p.xy_m[1] * 1e3:.3f}",
                *(f"{v:.6f}" for v in p.surface_m), *(f"{v:.6f}" for v in p.normal),
                int(p.reachable), int(r.contact), f"{r.stiffness_n_m:.3f}",
                f"{r.normal_force_n / G0 * 1e3:.3f}", f"{r.depth_m * 1e3:.4f}", f"{chi:.4f}",
                f"{float(t.stiffness_at(p.xy_m)):.3f}", r.note.replace("\n", " "),
            ]
        )  # fmt: skip
    (out / "stiffness_map.csv").write_text(buf.getvalue(), encoding="utf-8")
    files = ["stiffness_map.csv"]
    det = _detect(results)
    xy = np.array([r.plan.xy_m for r in results])
    nod = np.asarray(t.nodule_center_m)
    summary: dict[str, Any] = {
        "points": len(results),
        "reachable": sum(r.plan.reachable for r in results),
        "measured": int(sum(math.isfinite(r.stiffness_n_m) for r in results)),
        "nodule_true_centre_m": nod.tolist(),
        "nodule_radius_m": t.nodule_radius_m,
        "detected": det,
        "paths_within_curvature_bound": all(r.plan.path_feasible for r in results),
    }
    if det is not None:
        tol = t.nodule_radius_m + 0.5 * _spacing(xy)
        dc = float(np.linalg.norm(np.asarray(det["centre_m"]) - nod))
        dm = float(np.linalg.norm(np.asarray(det["max_point_m"]) - nod))
        summary.update(
            detected_centre_error_m=dc,
            max_point_error_m=dm,
            tolerance_m=tol,
            over_nodule=bool(dc <= tol and dm <= tol),
        )
    (out / "palpation.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    files.append("palpation.json")
    if o.plots:
        from continuum_wrench.experiments.figures import plot_chi_map, plot_stiffness_map

        a, b, _ = t.semi_axes_m
        k = np.array([r.stiffness_n_m for r in results])
        chi = np.array([r.chi for r in results])
        plot_stiffness_map(
            xy[:, 0] * 1e3, xy[:, 1] * 1e3, k, out / "stiffness_map.png", (a * 1e3, b * 1e3),
            (nod[0] * 1e3, nod[1] * 1e3, t.nodule_radius_m * 1e3),
            None if det is None else (det["centre_m"][0] * 1e3, det["centre_m"][1] * 1e3),
        )  # fmt: skip
        plot_chi_map(xy[:, 0] * 1e3, xy[:, 1] * 1e3, chi, out / "chi_map.png", (a * 1e3, b * 1e3))
        files += ["stiffness_map.png", "chi_map.png"]
    if not o.dry_run:
        files.append("palpation.mcap")
    summary["files"] = files
    summary["out"] = str(out)
    return summary


def run_palpation_sync(o: PalpationOptions) -> dict[str, Any]:
    """:func:`run_palpation` in a fresh event loop (the CLI)."""
    return asyncio.run(run_palpation(o))
