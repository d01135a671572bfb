"""Palpation planning, pure (package doc: the plan, planning, moves between points).

The scan plan (TOML and defaults), the grid of points on the tissue, each point's standoff
pose and approach line by IK, and the paths between points; the ``palpate`` options.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.constants import G0
from continuum_wrench.errors import BadValueError
from continuum_wrench.estimation.ik import IKResult, probe_pose, solve_probe_ik
from continuum_wrench.estimation.path_smoothing import smooth_path
from continuum_wrench.experiments.session import ExperimentOptions
from continuum_wrench.sim_backend.tissue import TISSUE_KEYS, Tissue

__all__ = [
    "DEFAULT_SCAN_TOML",
    "PalpationOptions",
    "PalpationPlan",
    "PointPlan",
    "approach_line",
    "load_scan_plan",
    "min_clearance_m",
    "needed_travel_m",
    "park_pose",
    "parse_scan_plan",
    "plan_scan",
    "sweep_clearance",
]

DEFAULT_SCAN_TOML = """\
# Experiment II (Xu & Simaan 2010): palpation of a 50 x 40 x 16 mm prostate model at 0.5 mm
# depth. The dome is placed where the probe of the Table II robot at
# psi = [50, 0, 50, 90, 50, 180] deg meets its apex along the dome axis.
[palpation]
probe_length_m = 0.025
depth_m = 0.0005
depth_tolerance_m = 0.0002
force_limit_g = 50.0
standoff_m = 0.004
approach_limit_m = 0.006
registration_tolerance_m = 0.001
retract_m = 0.008
approach_speed_m_s = 0.003
press_speed_m_s = 0.001
path_speed_m_s = 0.01
contact_force_g = 2.0
curvature_max_1_m = 1000.0
path_step_m = 0.001
position_tolerance_m = 0.0001
axis_tolerance_deg = 3.0
chi_max = 2.0
# a 6 x 5 grid (3.5 x 3.75 mm) over the lobe the robot reaches with the probe along the
# normal and chi <= 2: 23 of its 30 points are reachable, within 2.7 mm of 84 % of that
# part of the footprint (about 280 mm^2 of 1571; docs/experiments.md)
grid = [6, 5]
grid_bounds_m = [[-0.010, 0.0075], [-0.015, 0.0]]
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
    "depth_tolerance_m",
    "force_limit_g",
    "standoff_m",
    "approach_limit_m",
    "registration_tolerance_m",
    "retract_m",
    "approach_speed_m_s",
    "press_speed_m_s",
    "path_speed_m_s",
    "contact_force_g",
    "curvature_max_1_m",
    "path_step_m",
    "position_tolerance_m",
    "axis_tolerance_deg",
    "chi_max",
    "grid",
    "grid_fraction",
    "grid_bounds_m",
    "points_m",
    "settle_s",
    "window_s",
    "move_duration_s",
)

#: the approach line is solved by IK at this spacing of tip travel (a straight joint-space
#: line over the whole 10 mm approach left the tip up to 2 mm off the normal: a stiffness
#: read 1.5-2 mm from the planned point)
LINE_STEP_M = 0.5e-3
#: the moves between points: retract heights tried (from retract_m down to standoff_m),
#: the probe axis tolerance along a path (free space: the position matters), the least tip
#: clearance from the registered tissue (at most half the standoff), the park heights over
#: the apex (the first that the robot reaches)
PATH_HEIGHTS = 4
PATH_AXIS_TOLERANCE_RAD = math.radians(10.0)
MIN_CLEARANCE_M = 1.0e-3
PARK_HEIGHTS_M = (10e-3, 8e-3, 6e-3)
#: the command leads the processed sample's tip by at most this near the surface (it is
#: also at most NEAR_LEAD_FRACTION of the depth limit), and by at most FAR_LEAD_M farther out
NEAR_LEAD_M = 0.25e-3
NEAR_LEAD_FRACTION = 0.4
FAR_LEAD_M = 1.0e-3


@dataclass(frozen=True)
class PalpationPlan:
    """A scan plan (see the package doc; SI)."""

    tissue: Tissue
    tissue_table: Mapping[str, Any]
    points_xy_m: np.ndarray  # (m, 2) footprint points in the tissue frame, in scan order
    probe_length_m: float = 0.025
    depth_m: float = 0.5e-3
    depth_tolerance_m: float = 0.2e-3
    force_limit_n: float = 50e-3 * G0
    standoff_m: float = 4e-3
    approach_limit_m: float = 6e-3
    registration_tolerance_m: float = 1e-3
    retract_m: float = 8e-3
    approach_speed_m_s: float = 3e-3
    press_speed_m_s: float = 1e-3
    path_speed_m_s: float = 0.01
    contact_force_n: float = 2.0e-3 * G0
    curvature_max_1_m: float = 1000.0
    path_step_m: float = 1e-3
    position_tolerance_m: float = 1e-4
    axis_tolerance_rad: float = math.radians(3.0)
    chi_max: float = 2.0
    settle_s: float = 0.2
    window_s: float = 0.2
    move_duration_s: float = 0.6
    #: footprint area (m^2) each grid point stands for (0: explicit points, estimated)
    cell_area_m2: float = 0.0
    text: str = ""

    def samples(self, seconds: float) -> int:
        return max(1, round(seconds * 1000.0))

    @property
    def depth_limit_m(self) -> float:
        """How far past contact the tip may be: ``depth_m + depth_tolerance_m``."""
        return self.depth_m + self.depth_tolerance_m

    @property
    def near_lead_m(self) -> float:
        return min(NEAR_LEAD_M, NEAR_LEAD_FRACTION * self.depth_limit_m)


def _grid(
    tissue: Tissue, nx: int, ny: int, xr: tuple[float, float], yr: tuple[float, float]
) -> np.ndarray:
    a, b, _ = tissue.semi_axes_m
    xs = np.linspace(xr[0], xr[1], nx) if nx > 1 else np.array([0.5 * (xr[0] + xr[1])])
    ys = np.linspace(yr[0], yr[1], ny) if ny > 1 else np.array([0.5 * (yr[0] + yr[1])])
    pts = []
    for i, x in enumerate(xs):  # serpentine order: short moves between points
        col = ys if i % 2 == 0 else ys[::-1]
        pts += [(x, y) for y in col if (x / a) ** 2 + (y / b) ** 2 < 0.95]
    return np.array(pts, float).reshape(-1, 2)


def _cell_area(pts: np.ndarray) -> float:
    """The footprint area one point of ``pts`` stands for: its nearest-neighbour spacing
    squared (median over the points), 0 for a single point."""
    if len(pts) < 2:
        return 0.0
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    d[d == 0] = np.inf
    return float(np.median(np.min(d, axis=1)) ** 2)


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

    a, b, _ = tissue.semi_axes_m
    given = [k for k in ("points_m", "grid_fraction", "grid_bounds_m") if k in p]
    if len(given) > 1 or ("points_m" in p and "grid" in p):
        raise BadValueError(
            f"{where}: give points_m, or grid with grid_fraction or grid_bounds_m, not "
            f"{' and '.join(given + (['grid'] if 'grid' in p and 'points_m' in p else []))}"
        )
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
        out = (pts[:, 0] / a) ** 2 + (pts[:, 1] / b) ** 2 >= 0.95
        if np.any(out):
            raise BadValueError(f"{where}.points_m[{int(np.argmax(out))}] is off the dome")
        cell = _cell_area(pts)
    else:
        g = p.get("grid", [5, 4])
        if (
            not isinstance(g, list)
            or len(g) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 50 for v in g)
        ):
            raise BadValueError(f"{where}.grid must be [nx, ny], integers in [1, 50]")
        if "grid_bounds_m" in p:
            raw = p["grid_bounds_m"]
            if not isinstance(raw, list) or len(raw) != 2:
                raise BadValueError(f"{where}.grid_bounds_m must be [[x0, x1], [y0, y1]]")
            xr = schema.vector({"v": raw[0]}, "v", f"{where}.grid_bounds_m[0]", 2, ())
            yr = schema.vector({"v": raw[1]}, "v", f"{where}.grid_bounds_m[1]", 2, ())
            for r, semi, name in ((xr, a, "x"), (yr, b, "y")):
                if not (-semi < r[0] <= r[1] < semi):
                    raise BadValueError(
                        f"{where}.grid_bounds_m: the {name} range {list(r)} must be increasing "
                        f"and inside the footprint (+-{semi:g} m)"
                    )
        else:
            frac = num("grid_fraction", 0.4, 0.0, 0.95)
            xr, yr = (-frac * a, frac * a), (-frac * b, frac * b)
        pts = _grid(tissue, g[0], g[1], xr, yr)
        if len(pts) == 0:
            raise BadValueError(f"{where}: the grid has no point on the dome")
        dx = (xr[1] - xr[0]) / (g[0] - 1) if g[0] > 1 else 0.0
        dy = (yr[1] - yr[0]) / (g[1] - 1) if g[1] > 1 else 0.0
        cell = dx * dy if dx > 0 and dy > 0 else _cell_area(pts)
    contact = num("contact_force_g", 2.0, 0.0, 1000.0) * 1e-3 * G0
    limit = num("force_limit_g", 50.0, 0.0, 1000.0) * 1e-3 * G0
    if limit <= 2.0 * contact:
        raise BadValueError(
            f"{where}.force_limit_g must be more than twice contact_force_g "
            f"({limit / G0 * 1e3:g} g against {contact / G0 * 1e3:g} g)"
        )
    standoff = num("standoff_m", 4e-3, 0.0, 0.05)
    return PalpationPlan(
        tissue=tissue,
        tissue_table=dict(data["tissue"]),
        points_xy_m=pts,
        probe_length_m=num("probe_length_m", 0.025, 0.0, 1.0),
        depth_m=num("depth_m", 0.5e-3, 0.0, 0.01),
        depth_tolerance_m=num("depth_tolerance_m", 0.2e-3, 0.0, 0.005),
        force_limit_n=limit,
        standoff_m=standoff,
        approach_limit_m=num("approach_limit_m", 6e-3, 0.0, 0.02),
        registration_tolerance_m=num("registration_tolerance_m", 1e-3, 0.0, 0.05),
        retract_m=num("retract_m", 8e-3, 0.0, 0.05),
        approach_speed_m_s=num("approach_speed_m_s", 3e-3, 0.0, 0.05),
        press_speed_m_s=num("press_speed_m_s", 1e-3, 0.0, 0.05),
        path_speed_m_s=num("path_speed_m_s", 0.01, 0.0, 0.2),
        contact_force_n=contact,
        curvature_max_1_m=num("curvature_max_1_m", 1000.0, 0.0, 1e5),
        path_step_m=num("path_step_m", 1e-3, 0.0, 0.05),
        position_tolerance_m=num("position_tolerance_m", 1e-4, 0.0, 0.005),
        axis_tolerance_rad=math.radians(num("axis_tolerance_deg", 3.0, 0.0, 30.0)),
        chi_max=num("chi_max", 2.0, 0.0, 1e3),
        settle_s=schema.number(p, "settle_s", where, default=0.2, lo=0.0, hi=60.0),
        window_s=num("window_s", 0.2, 0.0, 60.0),
        move_duration_s=num("move_duration_s", 0.6, 0.0, 60.0),
        cell_area_m2=cell,
        text=text,
    )


def load_scan_plan(path: str | Path | None) -> PalpationPlan:
    """The plan at ``path`` or the default (:data:`DEFAULT_SCAN_TOML`)."""
    return schema.load_document(path, "scan plan", DEFAULT_SCAN_TOML, parse_scan_plan)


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
    #: the approach line, solved by IK every LINE_STEP_M along the normal: tip travel s
    #: (m, along -normal, 0 at the registered surface) and the configurations there
    line_s: np.ndarray | None = None
    line_psi: np.ndarray | None = None
    line_lateral_m: float = 0.0  # largest distance of the line's tip from the normal line
    line_chi_max: float = math.nan  # the largest chi (eq. 23) along it
    position_error_m: float = math.nan  # IK's remaining errors (the larger of the 2 poses)
    axis_error_rad: float = math.nan
    path_psi: list[np.ndarray] = field(default_factory=list)  # from the previous point
    path_retract_m: float = math.nan  # the retract height the path was found at
    #: without a path: configuration-space moves through these (the park pose, then the
    #: standoff pose, or the standoff pose alone), each checked for the tip's clearance
    move_via: list[np.ndarray] = field(default_factory=list)
    move_clearance_m: float = math.nan  # least tip clearance of the way from the last point
    path_length_m: float = 0.0
    path_feasible: bool = True  # the curvature bound was met at every corner
    path_kappa_max: float = 0.0


def _ik_once(
    model: Any, plan: PalpationPlan, tip: np.ndarray, axis: np.ndarray, psi0: np.ndarray
) -> IKResult:
    return solve_probe_ik(
        model, tip, axis, plan.probe_length_m, psi0, position_tol_m=2e-6, restarts=2,
        max_iterations=150,
    )  # fmt: skip


def within_tolerances(plan: PalpationPlan, r: IKResult) -> bool:
    """Reachable for the task: converged, or left within the plan's tolerances."""
    return r.converged or (
        r.position_error_m <= plan.position_tolerance_m
        and r.axis_error_rad <= plan.axis_tolerance_rad
    )


def _ik(
    model: Any,
    plan: PalpationPlan,
    tip: np.ndarray,
    axis: np.ndarray,
    seeds: Sequence[np.ndarray],
) -> tuple[IKResult, bool]:
    """IK from each seed in turn until one meets the task; the best result and whether it
    does (:func:`within_tolerances`)."""
    best: IKResult | None = None
    tried: list[np.ndarray] = []
    for seed in seeds:
        if any(np.allclose(seed, t) for t in tried):
            continue
        tried.append(seed)
        r = _ik_once(model, plan, tip, axis, seed)
        if within_tolerances(plan, r):
            return r, True
        if best is None or (
            r.position_error_m + 0.05 * r.axis_error_rad
            < best.position_error_m + 0.05 * best.axis_error_rad
        ):
            best = r
    assert best is not None
    return best, False


def _tolerance_text(plan: PalpationPlan) -> str:
    return (
        f" (task tolerance {plan.position_tolerance_m * 1e3:.3g} mm, "
        f"{math.degrees(plan.axis_tolerance_rad):.3g} deg)"
    )


def approach_line(
    model: Any, plan: PalpationPlan, pp: PointPlan, psi_standoff: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None, float, str]:
    """The approach along the normal line: IK every LINE_STEP_M of tip travel s from the
    standoff (s = -standoff) to the far end (s = approach_limit), each from the last.
    Where the robot cannot reach that far the line ends at its last reachable vertex, if
    that is past ``needed_travel_m`` (the tissue as far as the registration tolerance
    allows, pressed to the depth limit). Returns (s, psi (K, 2n), the largest lateral
    distance of the tip from the normal line between the vertices of the joint-space
    polyline, reason); s None if the line is too short (the reason says where it ends) or
    does not advance along the line."""
    n = pp.normal
    k = max(2, math.ceil((plan.standoff_m + plan.approach_limit_m) / LINE_STEP_M) + 1)
    s_all = np.linspace(-plan.standoff_m, plan.approach_limit_m, k)
    psi = [np.asarray(psi_standoff, float)]
    errors = [(pp.position_error_m, pp.axis_error_rad)]
    for s_k in s_all[1:]:
        r, ok = _ik(model, plan, pp.surface_m - s_k * n, -n, [psi[-1]])
        if not ok:
            if s_all[len(psi) - 1] >= needed_travel_m(plan):
                s_all = s_all[: len(psi)]  # the line ends here: still deep enough
                break
            why = (
                f"approach line at {s_k * 1e3:+.1f} mm (it must reach "
                f"{needed_travel_m(plan) * 1e3:+.1f} mm): {r.reason}{_tolerance_text(plan)}"
            )
            return None, None, 0.0, why
        psi.append(r.psi)
        errors.append((r.position_error_m, r.axis_error_rad))
    psi_arr = np.array(psi)
    # sensing: chi (eq. 23) along the line where contact can be; past the needed travel
    # the line may end where it gets too large (near a singular pose the estimate means
    # nothing: 245 N was read in free space at chi 5000), before it the point is refused
    chi = np.asarray(model.performance_index(psi_arr), float)
    # where contact can be (from the registration tolerance in), not the free approach
    bad = np.flatnonzero(~(chi <= plan.chi_max) & (s_all >= -plan.registration_tolerance_m))
    if bad.size:
        first = int(bad[0])
        if first == 0 or s_all[first - 1] < needed_travel_m(plan):
            why = (
                f"chi {chi[first]:.2f} > chi_max {plan.chi_max:g} at {s_all[first] * 1e3:+.1f} "
                "mm on the approach line (eq. 23: the sensed force errs too much there)"
            )
            return None, None, 0.0, why
        s_all, psi_arr, errors = s_all[:first], psi_arr[:first], errors[:first]
        chi = chi[:first]
    pp.line_chi_max = float(chi[s_all >= -plan.registration_tolerance_m].max())
    pp.position_error_m = max(e[0] for e in errors)
    pp.axis_error_rad = max(e[1] for e in errors)
    q = model.joint_values(psi_arr)
    chord = q[-1] - q[0]
    t = (q - q[0]) @ chord
    if not np.all(np.diff(t) > 0):
        return None, None, 0.0, "the approach line's joint path does not advance steadily"
    mid = model.configuration(0.5 * (q[1:] + q[:-1]))
    tip, _ = probe_pose(model, np.vstack([psi_arr, mid]), plan.probe_length_m)
    rel = tip - pp.surface_m
    lateral = float(np.max(np.linalg.norm(rel - np.outer(rel @ n, n), axis=1)))
    return s_all, psi_arr, lateral, ""


def sweep_clearance(
    model: Any, plan: PalpationPlan, psi_a: np.ndarray, psi_b: np.ndarray, samples: int = 101
) -> float:
    """The least clearance of the probe tip from the registered tissue along the
    configuration-space move psi_a -> psi_b (the service's ``move_to``: bend vectors
    interpolated, ``daq.motion``)."""
    from continuum_wrench.daq.motion import bend_vectors, psi_from_bend_vectors

    s = np.linspace(0.0, 1.0, samples)
    u0, u1 = bend_vectors(np.asarray(psi_a, float)), bend_vectors(np.asarray(psi_b, float))
    path = u0 + s[:, None, None] * (u1 - u0)
    psi = psi_from_bend_vectors(path, np.broadcast_to(np.asarray(psi_b)[1::2], path.shape[:-1]))
    tip, _ = probe_pose(model, psi, plan.probe_length_m)
    return float(np.min(plan.tissue.clearance_m(tip)))


def min_clearance_m(plan: PalpationPlan) -> float:
    """The least clearance a move between points may leave the probe tip."""
    return min(MIN_CLEARANCE_M, 0.5 * plan.standoff_m)


def park_pose(model: Any, plan: PalpationPlan, psi_start: np.ndarray) -> np.ndarray | None:
    """A pose with the probe tip over the dome's apex, along its axis (PARK_HEIGHTS_M, the
    highest the robot reaches): the way into the scan, and between points that no path
    joins, because configuration-space moves from there stay clear of the dome."""
    apex, normal = plan.tissue.surface_point([0.0, 0.0])
    for h in PARK_HEIGHTS_M:
        r, ok = _ik(model, plan, apex + h * normal, -normal, [psi_start])
        if ok:
            return r.psi
    return None


def needed_travel_m(plan: PalpationPlan) -> float:
    """How far past the registered surface an approach line must reach (at least): the
    tissue up to the registration tolerance behind it, pressed to the depth limit."""
    return min(plan.approach_limit_m, plan.registration_tolerance_m + plan.depth_limit_m)


def plan_scan(model: Any, plan: PalpationPlan, psi_start: np.ndarray) -> list[PointPlan]:
    """IK for every point (standoff pose and the approach line along the normal) and a
    collision-free way from the last reachable point (pure): a smoothed path, or
    configuration-space moves (direct, else through the park pose) whose tip stays clear
    of the registered tissue. The first point's way is from the park pose (the robot's
    pose is known only when the scan starts: ``run_palpation`` checks that move)."""
    pts, normals = plan.tissue.surface_point(plan.points_xy_m)
    pts, normals = np.atleast_2d(pts), np.atleast_2d(normals)
    out: list[PointPlan] = []
    start = np.asarray(psi_start, float)
    park = park_pose(model, plan, start)
    psi = start
    prev: PointPlan | None = None
    for i, (xy, p, n) in enumerate(zip(plan.points_xy_m, pts, normals, strict=True)):
        pp = PointPlan(i, xy, p, n, False)
        # seeds: the last point's pose, the nearest reachable point's, the start pose
        near = sorted(
            (q for q in out if q.reachable), key=lambda q: float(np.linalg.norm(q.xy_m - xy))
        )
        seeds = [psi, *(q.psi_standoff for q in near[:1] if q.psi_standoff is not None), start]
        why = _plan_point(model, plan, pp, seeds)
        if not why:
            why = _plan_way(model, plan, prev, pp, park)
        if why:
            pp.reason = why
            out.append(pp)
            continue
        pp.reachable = True
        assert pp.psi_standoff is not None
        psi, prev = pp.psi_standoff, pp
        out.append(pp)
    return out


def _plan_point(model: Any, plan: PalpationPlan, pp: PointPlan, seeds: Sequence[Any]) -> str:
    """The standoff pose and the approach line, from each seed in turn (the redundant DOF
    gives branches that differ in reach and in chi); "" when found, else the first reason."""
    reasons: list[str] = []
    tried: list[np.ndarray] = []
    p, n = pp.surface_m, pp.normal
    for seed in seeds:
        if any(np.allclose(seed, t) for t in tried):
            continue
        tried.append(np.asarray(seed, float))
        r1, ok = _ik(model, plan, p + plan.standoff_m * n, -n, [seed])
        pp.position_error_m, pp.axis_error_rad = r1.position_error_m, r1.axis_error_rad
        if not ok:
            reasons.append(r1.reason + _tolerance_text(plan))
            continue
        line_s, line_psi, lateral, why = approach_line(model, plan, pp, r1.psi)
        if line_s is None or line_psi is None:
            reasons.append(why)
            continue
        pp.psi_standoff, pp.psi_far = r1.psi, line_psi[-1]
        pp.line_s, pp.line_psi, pp.line_lateral_m = line_s, line_psi, lateral
        return ""
    return reasons[0] if reasons else "no seed for the inverse kinematics"


def _plan_way(
    model: Any, plan: PalpationPlan, a: PointPlan | None, b: PointPlan, park: np.ndarray | None
) -> str:
    """The way to b's standoff pose from a's (from the park pose for the first point):
    a smoothed path, else configuration-space moves that keep the tip clear of the
    tissue. "" when found, else why not."""
    assert b.psi_standoff is not None
    need = min_clearance_m(plan)
    if a is not None and _plan_path(model, plan, a, b):
        return ""
    ways: list[list[np.ndarray]] = []
    if a is not None:
        ways.append([b.psi_standoff])
    if park is not None:
        ways.append([park, b.psi_standoff])
    start = a.psi_standoff if a is not None else None
    for way in ways:
        legs = [(x, y) for x, y in zip([start, *way[:-1]], way, strict=True) if x is not None]
        clear = min((sweep_clearance(model, plan, x, y) for x, y in legs), default=math.inf)
        if clear >= need:
            b.move_via, b.move_clearance_m = way, clear
            return ""
    if park is None and a is None:
        b.move_via = [b.psi_standoff]  # checked from the robot's pose when the scan starts
        return ""
    what = f"point {a.index}" if a is not None else "the park pose"
    return (
        f"no way from {what} keeps the probe {need * 1e3:.1f} mm clear of the tissue (no "
        f"smoothed path, and configuration-space moves would sweep the tip into it)"
    )


def _plan_path(model: Any, plan: PalpationPlan, a: PointPlan, b: PointPlan) -> bool:
    """Tip path S_a -> R_a -> R_b -> S_b, smoothed (curvature bound) and solved by IK, at
    the plan's retract height or, where the robot cannot reach that high along the
    normals, lower ones down to the standoff. True when one is found (``b.path_psi``)."""
    assert a.psi_standoff is not None and b.psi_standoff is not None
    need = min_clearance_m(plan)
    heights = np.unique(np.linspace(plan.retract_m, plan.standoff_m, PATH_HEIGHTS))[::-1]
    for h in heights:
        way = np.array(
            [
                a.surface_m + plan.standoff_m * a.normal,
                a.surface_m + h * a.normal,
                b.surface_m + h * b.normal,
                b.surface_m + plan.standoff_m * b.normal,
            ]
        )
        keep = [0] + [k for k in range(1, 4) if np.linalg.norm(way[k] - way[k - 1]) > 1e-6]
        way = way[keep]
        if len(way) < 2:
            return False
        path = smooth_path(way, plan.curvature_max_1_m)
        pts, s, kap = path.sample(plan.path_step_m)
        if np.min(plan.tissue.clearance_m(pts)) < need:
            continue
        frac = s / s[-1] if s[-1] > 0 else np.zeros_like(s)
        psi = a.psi_standoff
        seq: list[np.ndarray] = []
        for pt, f in zip(pts[1:-1], frac[1:-1], strict=True):
            axis = -((1 - f) * a.normal + f * b.normal)
            r = solve_probe_ik(
                model, pt, axis, plan.probe_length_m, psi, position_tol_m=2e-6,
                axis_tol_rad=PATH_AXIS_TOLERANCE_RAD, restarts=0, max_iterations=150,
            )  # fmt: skip
            if not (r.converged or r.position_error_m <= plan.position_tolerance_m):
                break
            psi = r.psi
            seq.append(psi)
        else:
            seq.append(b.psi_standoff)
            tips, _ = probe_pose(model, np.array(seq), plan.probe_length_m)
            if np.min(plan.tissue.clearance_m(tips)) < need:
                continue
            b.path_psi, b.path_retract_m = seq, float(h)
            b.path_feasible, b.path_length_m = path.feasible, path.length
            b.path_kappa_max = float(np.max(kap))
            return True
    return False


@dataclass(kw_only=True)
class PalpationOptions(ExperimentOptions):
    """``palpate`` arguments (``plan`` may be given first, by position)."""

    plan: PalpationPlan = field(kw_only=False)
    out_dir: Path = Path("palpation")
    start_psi_deg: Sequence[float] = (50.0, 0.0, 50.0, 90.0, 50.0, 180.0)
    dry_run: bool = False
