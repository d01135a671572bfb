"""Experiment II: palpation stiffness map (``continuum-wrench palpate``).

The plan gives the tissue's registered pose and size (the paper's 50 x 40 x 16 mm prostate
model; ``sim_backend.tissue`` describes the geometry) and a grid of palpation points on
its upper surface. Planning (pure, before anything moves): each point's surface position
p_i and outward normal n_i; inverse kinematics (``estimation.ik``, 5-DOF: probe tip
position and probe axis along -n_i) for a standoff pose S_i = p_i + standoff n_i and then
every 0.5 mm of tip travel s along -n_i (s = 0 at the registered surface) to
``approach_limit_m`` past it: the approach line, a joint-space polyline (one straight
joint-space line over the whole approach left the tip up to 2 mm off the normal, so the
stiffness was read beside the planned point). Where the robot cannot go that far the line
ends early, if it still reaches ``registration_tolerance_m`` + the depth limit. A pose is
reached within the task's tolerances (``position_tolerance_m``, 0.1 mm, a fifth of the
depth; ``axis_tolerance_deg``, 3 deg), not only when the solver converges to 2 um, and
only where the robot senses well enough: chi (eq. 23) at most ``chi_max`` (2.0) on the line
from ``registration_tolerance_m`` before the surface to the travel the press may need.

Moves between points never sweep the probe through the registered tissue (at least
min(1 mm, standoff / 2) of clearance, checked along each move): a tip path S_i -> R_i ->
R_i+1 -> S_i+1 (R = p + retract n) smoothed with the continuous-curvature Bezier method
(``estimation.path_smoothing``, curvature bound from the plan) and solved by IK along it,
at the plan's retract height or lower ones down to the standoff where the robot cannot
reach that high along the normals; else configuration-space moves, direct or through a
park pose over the apex (the way into the scan too: the move from the robot's pose is
checked when the scan starts); else the point is reported unreachable.

Execution: one controller per point (:class:`PressController`, on the service's per-cycle
hook) decides everything from the samples the loop processes, in their order, so a loop
that runs behind the board (a loaded machine: hundreds of milliseconds) slows the probe
down instead of pushing it deeper. The old approach streamed on the wall clock, stopped a
sample-lag too late (0.4-1 s x 3 mm/s: 1-3 mm deep) and took its "contact" and "depth"
windows from samples of a robot still moving (a NaN or a negative stiffness):

1. tare: at the standoff pose, once the samples show the actuators there, settle and
   average a window: the reference force and its noise; the contact threshold is
   ``contact_force_g`` or 4 sigma of that noise, whichever is larger;
2. approach along the line. The command may lead the tip position of the sample being
   processed by at most the lead: 0.25 mm (at most 0.4 x the depth limit) within
   ``registration_tolerance_m`` of the registered surface, up to 1 mm farther out (so it
   enters that zone only as the samples show the tip at its edge). The reference force is
   re-taken on the way (the moving baseline: the backbone friction turns with the motion,
   about a gram-force against the tare at rest). Contact is the first of 5 samples in a
   row over the threshold; its tip position s_c is the origin of every depth below;
3. window A a little past contact (where the command was when contact was seen, at least
   0.05 mm), then press on to s_c + ``depth_m`` (the command never goes further; it leads
   the samples only as far as the stiffness seen so far leaves room below the force
   limit), window B, stiffness = (F_B - F_A) / (d_B - d_A) along the normal (both windows
   after motion in the same direction: the backbone friction cancels), then retract along
   the line to the standoff pose.

Safety, on every sample from the tare to the end of the retract: a normal force above
``force_limit_g`` or a tip more than ``depth_m + depth_tolerance_m`` past contact is a
fault (``PALPATE_FORCE_LIMIT`` / ``PALPATE_OVERSHOOT``): the service holds motion (disables
it on the board), the point is marked faulted, the scan stops, everything measured so far
is written and ``palpate`` exits 3 with one line naming the point, the depth reached and
the limits. So is any hold of the service during the scan (a sample gap, a loop overrun:
on a simulated rig the session allows the loop SIM_STALE_AFTER_S, 5 s, behind the board,
since the press is safe at any lag).

A reading is valid when contact was made, both windows are valid estimates, the baseline
d_B - d_A is at least 0.1 mm, the force at depth is at least twice the threshold, the
stiffness is positive and its eq. (22) bound ((b_A + b_B) / (d_B - d_A), b the force bound
of each window) is below the reading. Invalid readings are NaN in the map (drawn as not
measured) with the reason in ``note``; ``measured_stiffness_n_m`` keeps the raw value.

Detection: only from at least 3 valid points, and only when the maximum is a clear
outlier: (max - median of the rest) >= 4 x max(1.4826 MAD of the rest, 5 % of their
median, the median eq. (22) stiffness bound). Otherwise ``over_nodule`` is null and
``detection.reason`` says why.

Outputs: ``stiffness_map.csv`` and ``stiffness_map.png`` (over the dome's footprint),
``chi_map.png`` (the performance index, eq. 23, at every point, as the paper's Fig. 3),
``palpation.json`` (per-point results, the detection against the true nodule when the
plan carries it, the coverage of the footprint), ``palpation.mcap``.

Plan (TOML, units in key names)::

    [palpation]
    probe_length_m = 0.025
    depth_m = 0.0005
    depth_tolerance_m = 0.0002    # past contact beyond depth_m + this: a fault
    force_limit_g = 50.0          # normal force above this: a fault
    standoff_m = 0.004
    approach_limit_m = 0.006      # give up beyond the nominal surface by this much
    registration_tolerance_m = 0.001   # slow, tightly led approach this close to it
    retract_m = 0.008
    approach_speed_m_s = 0.003
    press_speed_m_s = 0.001       # near the surface and into the tissue
    path_speed_m_s = 0.01
    contact_force_g = 2.0
    curvature_max_1_m = 1000.0    # path smoothing bound (1 / minimum radius)
    path_step_m = 0.001
    position_tolerance_m = 0.0001 # IK: a point is reachable within these
    axis_tolerance_deg = 3.0
    chi_max = 2.0                 # and senses well enough (eq. 23) along its approach
    grid = [5, 4]                 # points along the footprint's x and y, over
    grid_fraction = 0.4           # this fraction of the semi-axes, or over
    grid_bounds_m = [[x0, x1], [y0, y1]]   # these footprint ranges, or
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
import bisect
import collections
import contextlib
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
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.motion import minimum_jerk
from continuum_wrench.errors import BadValueError, ContinuumWrenchError
from continuum_wrench.estimation.ik import IKResult, probe_pose, solve_probe_ik
from continuum_wrench.estimation.path_smoothing import smooth_path
from continuum_wrench.experiments.session import (
    SETTLED_M,
    Session,
    SessionOptions,
    progress_line,
)
from continuum_wrench.sim_backend.tissue import TISSUE_KEYS, Tissue

__all__ = [
    "DEFAULT_SCAN_TOML",
    "PalpationOptions",
    "PalpationPlan",
    "PointPlan",
    "PointResult",
    "PressController",
    "detect",
    "load_scan_plan",
    "min_clearance_m",
    "parse_scan_plan",
    "plan_scan",
    "point_result",
    "run_palpation",
    "run_palpation_sync",
    "sweep_clearance",
    "within_tolerances",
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
#: the simulated board's host-heartbeat watchdog in a palpation session (unless the
#: scenario sets it)
SIM_HOST_HEARTBEAT_S = 2.0
#: the stale-sample and loop-overrun budget of a palpation session on a simulated rig
SIM_STALE_AFTER_S = 5.0
#: configuration-space moves take this many times the shortest duration the limits allow
MOVE_SLOWDOWN = 2.0
#: the command leads the processed sample's tip by at most this near the surface (it is
#: also at most NEAR_LEAD_FRACTION of the depth limit), and by at most FAR_LEAD_M farther out
NEAR_LEAD_M = 0.25e-3
NEAR_LEAD_FRACTION = 0.4
FAR_LEAD_M = 1.0e-3
#: a force limit fault needs this many valid samples in a row over it (as the teleop
#: controller's hard limit: one sample is not a force)
FORCE_LIMIT_SAMPLES = 3
#: pressing, the lead follows the stiffness seen (once STIFFNESS_LEAD_MIN_M past contact)
STIFFNESS_LEAD_MIN_M = 0.05e-3
PRESS_LEAD_MIN_M = 0.02e-3
#: contact: this many samples in a row over the threshold; the threshold is at least this
#: many standard deviations of the tare window's normal force
CONTACT_SAMPLES = 5
CONTACT_SIGMAS = 4.0
#: the moving baseline: the normal force over the last BASELINE_SAMPLES samples of the
#: approach outside the near zone, once the tip moved BASELINE_SETTLE_M (the backbone
#: friction turns with the motion: about 1 gram-force against the tare at rest); at least
#: BASELINE_MIN_SAMPLES of them, or the tare stays the reference
BASELINE_SAMPLES = 200
BASELINE_MIN_SAMPLES = 50
BASELINE_SETTLE_M = 0.3e-3
FRICTION_ALLOWANCE_N = 3e-3 * G0
#: window A at least this far past contact; d_B - d_A at least MIN_BASELINE_M
FIRST_WINDOW_M = 0.05e-3
MIN_BASELINE_M = 0.1e-3
#: the retract speeds up to the path speed this far outside the contact point
RETRACT_CLEAR_M = 0.3e-3
#: tip acceleration of the line moves (m/s^2), and the longest time step one control cycle
#: may advance the command by (a stalled loop must not make the command jump)
LINE_ACCELERATION_M_S2 = 0.05
MAX_STEP_S = 0.02
#: samples to wait for the actuators to reach a hold before windowing anyway (an event)
ARRIVE_MAX_SAMPLES = 3000
#: a command the samples do not follow (the tip moves less than STALL_TRAVEL_M while not
#: at the setpoints) for this many samples is a fault
STALL_SAMPLES = 10_000
STALL_TRAVEL_M = 1e-6
#: invalid estimates in a row during the approach before the point is given up
INVALID_MAX_SAMPLES = 50
#: detection: valid points needed, and the outlier test (module doc)
DETECT_MIN_POINTS = 3
DETECT_SIGMAS = 4.0
DETECT_RELATIVE_FLOOR = 0.05


@dataclass(frozen=True)
class PalpationPlan:
    """A scan plan (see the module doc; SI)."""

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


# ---------------------------------------------------------------------- execution
class _Stream:
    """Controller: streams joint setpoints along waypoints (quintic timing) in free space."""

    def __init__(self, q_path: np.ndarray, duration_s: float, start_q: np.ndarray) -> None:
        self.q = np.asarray(q_path, float)
        self.offset = np.asarray(start_q, float) - self.q[0]
        self.duration_ns = max(int(duration_s * 1e9), 1)
        self.t0: int | None = None
        self.t_ns = 0
        self._last_ns = 0
        self.done = False
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.q, axis=0), axis=1))])
        self.s = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(s))

    def step(self, inp: ControlInput) -> ControlOutput:
        # the path's own time advances with the loop clock, at most MAX_STEP_S a cycle:
        # after a stall of the host the path resumes where it was instead of jumping ahead
        # (past the board's following-error limit)
        if self.t0 is None:
            self.t0, self.t_ns = inp.now_ns, 0
        else:
            self.t_ns += min(inp.now_ns - self._last_ns, int(MAX_STEP_S * 1e9))
        self._last_ns = inp.now_ns
        tau = min(1.0, self.t_ns / self.duration_ns)
        u = minimum_jerk(tau)
        q = np.array([np.interp(u, self.s, self.q[:, j]) for j in range(self.q.shape[1])])
        q = q + (1.0 - u) * self.offset
        self.done = tau >= 1.0
        return ControlOutput(setpoints_m=q)


class _Window:
    """Means over processed samples (the controller's own window: the samples' order)."""

    def __init__(self, normal: np.ndarray) -> None:
        self.normal = normal
        self.n = 0
        self.force = np.zeros(3)
        self.psi: np.ndarray | None = None
        self.chi = 0.0
        self.bound = 0.0
        self.valid = 0
        self.fn_sum = 0.0
        self.fn_sq = 0.0

    def add(self, est: Any) -> None:
        f = np.asarray(est.force_n, float)
        fn = float(f @ self.normal)
        self.n += 1
        self.force += f
        self.psi = np.array(est.psi, float) if self.psi is None else self.psi + est.psi
        self.chi += est.chi
        self.bound += est.force_bound_n
        self.valid += bool(est.valid)
        self.fn_sum += fn
        self.fn_sq += fn * fn

    def result(self) -> dict[str, Any]:
        n = max(self.n, 1)
        mean = self.fn_sum / n
        var = max(self.fn_sq / n - mean * mean, 0.0) * n / max(n - 1, 1)
        assert self.psi is not None
        return {
            "n": self.n,
            "force_n": self.force / n,
            "psi": self.psi / n,
            "chi": self.chi / n,
            "force_bound_n": self.bound / n,
            "valid_fraction": self.valid / n,
            "fn_std_n": math.sqrt(var),
        }


class PressController:
    """One palpation point on the service's control hook (module doc, steps 1-3).

    Everything is decided from the sample being processed: its actuator positions give
    the tip's travel s along the approach line (the planned polyline), its estimate the
    normal force. The command moves along the line at most ``lead`` ahead of that s while
    it approaches or presses, so the tip can never be much deeper than the samples show,
    however far the loop runs behind them. ``finished`` when the probe is back at the
    standoff pose, or at a fault (then the service holds motion).

    The line is the joint-space polyline through the planned configurations (``q_line``,
    one per entry of ``pp.line_s``; the first is replaced by ``q_start``, the setpoints
    the probe stands at). A sample's positions are placed on it by their projection on
    the chord from the first to the last vertex (the planner checked that it advances).
    """

    def __init__(
        self, plan: PalpationPlan, pp: PointPlan, q_start: np.ndarray, q_line: np.ndarray
    ) -> None:
        assert pp.line_s is not None
        self.plan, self.point = plan, pp
        q = np.array(q_line, float)
        q[0] = np.asarray(q_start, float)
        self.q_line = q
        self.q0 = q[0].copy()
        chord = q[-1] - q[0]
        self._w = chord / float(chord @ chord)  # projection of positions on the chord
        t = (q - q[0]) @ self._w
        if not np.all(np.diff(t) > 0):
            raise BadValueError(f"point {pp.index}: the approach line does not advance")
        self._t_list = [float(v) for v in t]
        self._s_list = [float(v) for v in pp.line_s]
        self.s_start, self.s_end = self._s_list[0], self._s_list[-1]
        self.normal = np.asarray(pp.normal, float)
        self.n_settle = plan.samples(plan.settle_s) if plan.settle_s > 0 else 0
        self.n_window = plan.samples(plan.window_s)
        self.phase = "tare"
        self.s_cmd = self.s_start  # the command's tip travel
        self.q_cmd = self.q0.copy()  # its setpoints
        self.s_target = self.s_start
        self.speed = 0.0
        self._last_ns: int | None = None
        self._win: _Window | None = None
        self._settle_left = 0
        self._waited = 0
        self._invalid_run = 0
        self._progress_s, self._stalled = self.s_start, 0
        self._over = 0  # samples in a row over the force limit
        self._run: list[tuple[float, np.ndarray, int, float]] = []
        self.f_tare: np.ndarray | None = None
        #: the moving baseline's normal force against the tare (0 until it is taken)
        self.baseline_offset_n = 0.0
        self.baseline: dict[str, Any] | None = None
        self._moving: collections.deque[float] = collections.deque(maxlen=BASELINE_SAMPLES)
        self._moving_sum = 0.0
        self._baseline_done = False
        self.threshold_n = plan.contact_force_n
        self.tare: dict[str, Any] | None = None
        #: (s, psi, seq, normal force) of the first sample of the contact run
        self.contact: tuple[float, np.ndarray, int, float] | None = None
        self.windows: dict[str, dict[str, Any]] = {}
        self.max_depth_m = -math.inf  # past contact, from the samples
        self.max_force_n = -math.inf  # normal force above the tare
        self.max_lag_s = 0.0  # loop clock - sample arrival, the largest seen
        self.samples = 0
        self.fault: tuple[str, str] | None = None
        self.status = ""  # "", "no_contact", "invalid"
        self.note = ""
        self.finished = False

    # ---------------------------------------------------------------- the line
    # (scalar Python arithmetic: the controller runs in the loop, once per sample)
    def q_of(self, s: float) -> np.ndarray:
        """Setpoints at tip travel s: linear between the polyline's vertices."""
        s_tab = self._s_list
        if s <= s_tab[0]:
            return self.q_line[0].copy()
        if s >= s_tab[-1]:
            return self.q_line[-1].copy()
        i = min(bisect.bisect_right(s_tab, s) - 1, len(s_tab) - 2)
        f = (s - s_tab[i]) / (s_tab[i + 1] - s_tab[i])
        return self.q_line[i] + f * (self.q_line[i + 1] - self.q_line[i])

    def observed_s(self, positions_m: np.ndarray) -> float:
        """The tip travel of actuator positions on (or near) the line."""
        t = float(np.dot(np.asarray(positions_m, float) - self.q0, self._w))
        t_tab, s_tab = self._t_list, self._s_list
        if t <= t_tab[0]:
            return s_tab[0] + (t - t_tab[0]) * (s_tab[1] - s_tab[0]) / (t_tab[1] - t_tab[0])
        if t >= t_tab[-1]:
            return s_tab[-1]
        i = min(bisect.bisect_right(t_tab, t) - 1, len(t_tab) - 2)
        f = (t - t_tab[i]) / (t_tab[i + 1] - t_tab[i])
        return s_tab[i] + f * (s_tab[i + 1] - s_tab[i])

    def lead(self, s_obs: float, fn: float = 0.0) -> float:
        """How far the command may be ahead of the processed sample's tip: before contact
        the near lead close to the registered surface, more (up to FAR_LEAD_M) farther out;
        pressing, as far as the stiffness seen so far says the force stays under half the
        way left to the force limit (at least PRESS_LEAD_MIN_M: a lagging loop then stops
        the press near the limit, not k x lag x speed past it)."""
        near = self.plan.near_lead_m
        if self.contact is None:
            return min(max(near, -s_obs - self.plan.registration_tolerance_m), FAR_LEAD_M)
        d = s_obs - self.contact[0]
        if d < STIFFNESS_LEAD_MIN_M:
            return near
        k = max((fn - self.contact[3]) / d, 1e-9)
        return max(PRESS_LEAD_MIN_M, 0.5 * (self.plan.force_limit_n - fn) / k)

    # ---------------------------------------------------------------- the cycle
    def step(self, inp: ControlInput) -> ControlOutput:
        if self.finished:
            return ControlOutput(setpoints_m=self.q_cmd)
        self.samples += 1
        self.max_lag_s = max(self.max_lag_s, (inp.now_ns - inp.stamp_ns) * 1e-9)
        est = inp.estimate
        s_obs = self.observed_s(inp.positions_m)
        arrived = float(np.abs(inp.positions_m - self.q_cmd).max()) <= SETTLED_M
        events: list[tuple[str, str, str]] = []
        if self.f_tare is not None:
            fn = float(np.dot(np.asarray(est.force_n) - self.f_tare, self.normal))
            fn -= self.baseline_offset_n
            if est.valid:
                self.max_force_n = max(self.max_force_n, fn)
            depth = s_obs - self.contact[0] if self.contact is not None else math.nan
            if self.contact is not None:
                self.max_depth_m = max(self.max_depth_m, depth)
            over = fn > self.plan.force_limit_n and bool(est.valid)
            self._over = self._over + 1 if over else 0
            if self._over >= FORCE_LIMIT_SAMPLES:
                return self._fail(
                    "PALPATE_FORCE_LIMIT",
                    f"normal force {fn / G0 * 1e3:.1f} g exceeds force_limit_g "
                    f"{self.plan.force_limit_n / G0 * 1e3:g} g "
                    f"({self._depth_text(depth)})",
                )
            if depth > self.plan.depth_limit_m:
                return self._fail(
                    "PALPATE_OVERSHOOT",
                    f"tip {depth * 1e3:.3f} mm past contact exceeds the depth limit "
                    f"{self.plan.depth_limit_m * 1e3:.3f} mm (depth_m "
                    f"{self.plan.depth_m * 1e3:g} + depth_tolerance_m "
                    f"{self.plan.depth_tolerance_m * 1e3:g} mm)",
                )
        else:
            fn, depth = 0.0, math.nan
        ph = self.phase
        if arrived or abs(s_obs - self._progress_s) > STALL_TRAVEL_M:
            self._progress_s, self._stalled = s_obs, 0
        else:
            self._stalled += 1
            if self._stalled > STALL_SAMPLES:
                return self._fail(
                    "PALPATE_STALLED",
                    f"the actuators did not follow the setpoints for {self._stalled} samples "
                    f"(tip {s_obs * 1e3:+.3f} mm from the registered surface, command "
                    f"{self.s_cmd * 1e3:+.3f} mm; {self._depth_text(depth)})",
                )
        if ph == "tare":
            w = self._collect(arrived, est, events)
            if w is not None:
                self._tared(w, events)
        elif ph == "approach":
            self._approach(inp, est, fn, s_obs, arrived, events)
        elif ph in ("first", "press"):
            if not est.valid:  # pressing blind: stand still, and give up if it lasts
                self._invalid_run += 1
                if self._invalid_run > INVALID_MAX_SAMPLES:
                    self._give_up("invalid", "the estimate became invalid while pressing")
                return ControlOutput(setpoints_m=self.q_cmd, events=events)
            self._invalid_run = 0
            if self.s_cmd >= self.s_target:
                w = self._collect(arrived, est, events)
                if w is not None:
                    self._windowed(w, events)
        elif ph == "retract" and self.s_cmd <= self.s_start and arrived:
            self.finished = True
        if not self.finished:
            self._advance(inp.now_ns, s_obs, fn)
        return ControlOutput(setpoints_m=self.q_cmd, events=events)

    def _depth_text(self, depth: float) -> str:
        lim = f"limit {self.plan.depth_limit_m * 1e3:.3f} mm"
        if math.isnan(depth):
            return f"before contact; depth {lim}"
        return f"tip {depth * 1e3:.3f} mm past contact, {lim}"

    def _fail(self, code: str, text: str) -> ControlOutput:
        self.fault = (code, f"point {self.point.index}: {text}")
        self.finished = True
        return ControlOutput(setpoints_m=self.q_cmd, fault=self.fault)

    def _collect(
        self, arrived: bool, est: Any, events: list[tuple[str, str, str]]
    ) -> dict[str, Any] | None:
        """Wait for the actuators at the hold, settle, average; the window when complete."""
        if self._win is None:
            if not arrived:
                self._waited += 1
                if self._waited < ARRIVE_MAX_SAMPLES:
                    return None
                events.append(
                    (
                        "warn",
                        "NOT_ARRIVED",
                        f"point {self.point.index}: actuators not within "
                        f"{SETTLED_M * 1e6:.1f} um of the setpoints after {self._waited} samples",
                    )
                )
            self._win = _Window(self.normal)
            self._settle_left = self.n_settle
            self._waited = 0
        if self._settle_left > 0:
            self._settle_left -= 1
            return None
        self._win.add(est)
        if self._win.n < self.n_window:
            return None
        w = self._win.result()
        self._win = None
        return w

    def _tared(self, w: dict[str, Any], events: list[tuple[str, str, str]]) -> None:
        self.tare = w
        self.f_tare = w["force_n"]
        self.threshold_n = max(self.plan.contact_force_n, CONTACT_SIGMAS * w["fn_std_n"])
        events.append(
            (
                "info",
                "PALPATE_TARE",
                f"point {self.point.index}: baseline over {w['n']} samples, normal-force noise "
                f"{w['fn_std_n'] / G0 * 1e3:.2f} g, contact threshold "
                f"{self.threshold_n / G0 * 1e3:.2f} g",
            )
        )
        if w["valid_fraction"] < 1.0:
            self._give_up("invalid", "the estimate is invalid at the standoff pose")
            return
        self.phase, self.s_target = "approach", self.s_end

    def _give_up(self, status: str, note: str) -> None:
        self.status, self.note = status, note
        self.phase, self.s_target = "retract", self.s_start

    def _approach(
        self,
        inp: ControlInput,
        est: Any,
        fn: float,
        s_obs: float,
        arrived: bool,
        events: list[tuple[str, str, str]],
    ) -> None:
        if not est.valid:
            self._invalid_run += 1
            self.s_target = self.s_cmd  # do not move on a reading that cannot be trusted
            if self._invalid_run > INVALID_MAX_SAMPLES:
                self._give_up("invalid", "the estimate became invalid during the approach")
            return
        self._invalid_run = 0
        self.s_target = self.s_end
        if not self._baseline_done:
            if s_obs > -self.plan.registration_tolerance_m:
                self._take_baseline(events)
            elif s_obs >= self.s_start + BASELINE_SETTLE_M:
                if len(self._moving) == self._moving.maxlen:
                    self._moving_sum -= self._moving[0]
                self._moving.append(fn)
                self._moving_sum += fn
        ref, thr = self._reference(s_obs)
        if fn - ref > thr:
            self._run.append((s_obs, np.array(est.psi, float), inp.seq, fn))
        else:
            self._run.clear()
        if len(self._run) >= CONTACT_SAMPLES:
            self.contact = self._run[0]
            s_c = self.contact[0]
            self.max_depth_m = s_obs - s_c
            self.phase, self.s_target = "first", max(self.s_cmd, s_c + FIRST_WINDOW_M)
            events.append(
                (
                    "info",
                    "PALPATE_CONTACT",
                    f"point {self.point.index}: contact at {s_c * 1e3:+.3f} mm from the "
                    f"registered surface (seq {self.contact[2]}), command "
                    f"{(self.s_cmd - s_c) * 1e3:.3f} mm past it, loop "
                    f"{(inp.now_ns - inp.stamp_ns) * 1e-6:.0f} ms behind the sample",
                )
            )
        elif self.s_cmd >= self.s_end and arrived:
            self._give_up("no_contact", "no contact within the approach limit")

    def _reference(self, s_obs: float) -> tuple[float, float]:
        """(reference normal force, threshold) for contact: the moving baseline once taken;
        before, the running mean of its samples once there are enough. Outside the near
        zone until then (the first BASELINE_SETTLE_M of travel and BASELINE_MIN_SAMPLES
        more) none is taken: the backbones break away from stiction and the moving force
        differs from the tare by up to 5 gram-force at some poses (a tissue that near is a
        registration error, and the force limit guards). Inside the zone without a
        baseline (a short approach): the tare, FRICTION_ALLOWANCE_N more while settling."""
        if self.baseline is not None:
            return 0.0, self.threshold_n
        settling = s_obs < self.s_start + BASELINE_SETTLE_M
        running = not self._baseline_done and len(self._moving) >= BASELINE_MIN_SAMPLES
        if running:
            return self._moving_sum / len(self._moving), self.threshold_n
        if not self._baseline_done and s_obs < -self.plan.registration_tolerance_m:
            return 0.0, math.inf  # breaking away (the force limit still guards)
        if self._baseline_done and not settling:
            return 0.0, self.threshold_n  # no baseline (a short approach): the tare's
        return 0.0, self.threshold_n + FRICTION_ALLOWANCE_N

    def _take_baseline(self, events: list[tuple[str, str, str]]) -> None:
        """Entering the near zone: the moving baseline replaces the tare's (module doc)."""
        self._baseline_done = True
        if len(self._moving) < BASELINE_MIN_SAMPLES:
            return
        v = np.array(self._moving)
        self.baseline_offset_n = float(v.mean())
        std = float(v.std(ddof=1))
        self.baseline = {"n": len(v), "offset_n": self.baseline_offset_n, "fn_std_n": std}
        self.threshold_n = max(self.plan.contact_force_n, CONTACT_SIGMAS * std)
        self._run.clear()
        events.append(
            (
                "info",
                "PALPATE_BASELINE",
                f"point {self.point.index}: moving baseline over {len(v)} samples "
                f"{self.baseline_offset_n / G0 * 1e3:+.2f} g from the tare, noise "
                f"{std / G0 * 1e3:.2f} g, contact threshold {self.threshold_n / G0 * 1e3:.2f} g",
            )
        )

    def _windowed(self, w: dict[str, Any], events: list[tuple[str, str, str]]) -> None:
        assert self.contact is not None
        if self.phase == "first":
            self.windows["a"] = w
            s_b = self.contact[0] + self.plan.depth_m
            self.phase, self.s_target = "press", max(self.s_cmd, s_b)
            return
        self.windows["b"] = w
        self.phase, self.s_target = "retract", self.s_start

    def _advance(self, now_ns: int, s_obs: float, fn: float) -> None:
        """Move the command toward the phase's target along the line (speed, lead)."""
        dt = 0.0 if self._last_ns is None else min((now_ns - self._last_ns) * 1e-9, MAX_STEP_S)
        self._last_ns = now_ns
        s_cmd, s_tgt = self.s_cmd, self.s_target
        if s_tgt == s_cmd:
            self.speed = 0.0
            return
        if self.phase == "tare" or dt <= 0.0:
            return
        inward = s_tgt > s_cmd
        plan = self.plan
        if inward:
            near = s_cmd >= -plan.registration_tolerance_m or self.contact is not None
            v_max = plan.press_speed_m_s if near else plan.approach_speed_m_s
        elif self.contact is None or s_cmd < self.contact[0] - RETRACT_CLEAR_M:
            v_max = max(plan.approach_speed_m_s, plan.path_speed_m_s)  # off the tissue
        else:
            v_max = plan.approach_speed_m_s
        self.speed = min(v_max, self.speed + LINE_ACCELERATION_M_S2 * dt)
        if inward:
            s_new = min(s_cmd + self.speed * dt, s_tgt)
            # never more than the lead ahead of what the samples show (so never past the
            # near zone's edge by more than the near lead before they show the tip there)
            s_new = max(min(s_new, s_obs + self.lead(s_obs, fn)), s_cmd)
        else:
            s_new = max(s_cmd - self.speed * dt, s_tgt)
        self.speed = min(self.speed, abs(s_new - s_cmd) / dt + LINE_ACCELERATION_M_S2 * dt)
        if s_new != s_cmd:
            self.s_cmd = s_new
            self.q_cmd = self.q_of(s_new)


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
    status: str = "not_run"  # measured, invalid, no_contact, faulted, unreachable, not_run
    contact: bool = False
    stiffness_n_m: float = math.nan  # valid readings only
    measured_stiffness_n_m: float = math.nan  # the raw reading, valid or not
    stiffness_bound_n_m: float = math.nan  # eq. (22) through the two windows
    normal_force_n: float = math.nan  # at depth, above the tare
    depth_m: float = math.nan  # window B past contact
    first_depth_m: float = math.nan  # window A past contact
    max_depth_m: float = math.nan  # deepest tip past contact the samples showed
    max_force_n: float = math.nan
    threshold_n: float = math.nan
    chi: float = math.nan
    force_bound_n: float = math.nan  # eq. (22) at the depth window
    loop_lag_max_s: float = math.nan
    fault: tuple[str, str] | None = None
    note: str = ""


def _nan_to_none(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def point_result(model: Any, plan: PalpationPlan, ctrl: PressController) -> PointResult:
    """What a finished :class:`PressController` measured (module doc: validity)."""
    pp = ctrl.point
    res = PointResult(pp, status=ctrl.status or "invalid", note=ctrl.note)
    res.threshold_n = ctrl.threshold_n
    res.loop_lag_max_s = ctrl.max_lag_s
    if math.isfinite(ctrl.max_force_n):
        res.max_force_n = ctrl.max_force_n
    if ctrl.contact is not None:
        res.contact = True
        res.max_depth_m = ctrl.max_depth_m
    if ctrl.tare is not None:
        res.chi = ctrl.tare["chi"]
        res.force_bound_n = ctrl.tare["force_bound_n"]
    if ctrl.fault is not None:
        _mark_faulted(res, *ctrl.fault)
    a, b = ctrl.windows.get("a"), ctrl.windows.get("b")
    if ctrl.contact is None or a is None or b is None or ctrl.f_tare is None:
        if ctrl.fault is None and not ctrl.status:
            res.note = res.note or "the point did not finish"
        return res
    n = pp.normal
    tip_c, _ = probe_pose(model, ctrl.contact[1], plan.probe_length_m)
    tip_a, _ = probe_pose(model, a["psi"], plan.probe_length_m)
    tip_b, _ = probe_pose(model, b["psi"], plan.probe_length_m)
    d_a, d_b = float(np.dot(tip_c - tip_a, n)), float(np.dot(tip_c - tip_b, n))
    f_a = float(np.dot(a["force_n"] - ctrl.f_tare, n)) - ctrl.baseline_offset_n
    f_b = float(np.dot(b["force_n"] - ctrl.f_tare, n)) - ctrl.baseline_offset_n
    base = d_b - d_a
    res.first_depth_m, res.depth_m, res.normal_force_n = d_a, d_b, f_b
    res.chi, res.force_bound_n = b["chi"], b["force_bound_n"]
    if base > 0:
        res.measured_stiffness_n_m = (f_b - f_a) / base
        res.stiffness_bound_n_m = (a["force_bound_n"] + b["force_bound_n"]) / base
    if res.status == "faulted":
        return res
    k, kb = res.measured_stiffness_n_m, res.stiffness_bound_n_m
    why = ""
    if min(a["valid_fraction"], b["valid_fraction"]) < 1.0:
        why = "the estimate was invalid in a window"
    elif base < MIN_BASELINE_M:
        why = (
            f"baseline {base * 1e3:.3f} mm between the windows is below "
            f"{MIN_BASELINE_M * 1e3:g} mm (the approach ran {d_a * 1e3:.3f} mm past contact)"
        )
    elif f_b < 2.0 * ctrl.threshold_n:
        why = (
            f"contact not confirmed: {f_b / G0 * 1e3:.2f} g at depth, below twice the "
            f"threshold ({2 * ctrl.threshold_n / G0 * 1e3:.2f} g)"
        )
    elif not k > 0:
        why = f"non-positive stiffness {k:.1f} N/m"
    elif kb > k:
        why = f"the eq. (22) bound +-{kb:.0f} N/m exceeds the reading {k:.0f} N/m"
    if why:
        res.status, res.note = "invalid", why
    else:
        res.status, res.stiffness_n_m = "measured", k
    return res


async def _stream(session: Session, q_path: np.ndarray, duration_s: float) -> None:
    """Stream a free-space joint path (no contact expected), then wait for the actuators."""
    svc = session.service
    assert svc is not None and session.backend is not None
    # from the last accepted setpoints, not the (lagging) measured positions
    last = session.backend.last_setpoints_m
    start = np.asarray(last or session.backend.device.positions_m, float)
    ctrl = _Stream(q_path, duration_s, start)
    svc.attach_controller(ctrl)
    try:
        while not ctrl.done:
            session._svc()  # raises if the loop stopped
            if svc.holding:
                return
            await asyncio.sleep(0.005)
        await session.wait_samples(5)
        await session.wait_arrived()  # the actuators lag the commands
    finally:
        svc.attach_controller(None)


async def _palpate_point(session: Session, plan: PalpationPlan, pp: PointPlan) -> PointResult:
    """Run a :class:`PressController` at one point (from its standoff pose) to its end."""
    svc = session.service
    assert svc is not None and session.backend is not None
    assert pp.line_psi is not None and pp.psi_standoff is not None
    model = session.model
    last = session.backend.last_setpoints_m
    q0 = np.asarray(last if last is not None else model.joint_values(pp.psi_standoff), float)
    ctrl = PressController(plan, pp, q0, model.joint_values(pp.line_psi))
    svc.attach_controller(ctrl)
    try:
        while not ctrl.finished and not svc.holding:
            session._svc()  # raises if the loop stopped
            await asyncio.sleep(0.005)
    finally:
        svc.attach_controller(None)
    res = point_result(model, plan, ctrl)
    if res.fault is None and svc.holding:
        _mark_faulted(res, "MOTION_HELD", _held_text(session))
    return res


def _held_text(session: Session) -> str:
    """Why the service holds motion: its hold codes and the board's fault, if any."""
    assert session.service is not None and session.backend is not None
    why = ", ".join(session.service.hold_reasons)
    fault = session.backend.device.last_fault
    if "DEVICE_FAULT" in session.service.hold_reasons and fault is not None:
        where = "" if fault.actuator == 255 else f" on actuator {fault.actuator}"
        why += f": the board faulted {fault.fault.name}{where}"
    return f"motion held ({why})"


def _mark_faulted(r: PointResult, code: str, text: str) -> None:
    """A fault at the point: no reading (NaN in the map; measured_stiffness_n_m keeps what
    the windows gave, if they were taken)."""
    r.status, r.note, r.fault = "faulted", text, (code, text)
    r.stiffness_n_m = math.nan


def _event_record(r: PointResult) -> dict[str, Any]:
    p = r.plan
    return {
        "point": p.index,
        "xy_mm": [round(float(v) * 1e3, 3) for v in p.xy_m],
        "status": r.status,
        "reachable": p.reachable,
        "contact": r.contact,
        "stiffness_n_m": _nan_to_none(r.stiffness_n_m),
        "measured_stiffness_n_m": _nan_to_none(r.measured_stiffness_n_m),
        "stiffness_bound_n_m": _nan_to_none(r.stiffness_bound_n_m),
        "normal_force_g": _nan_to_none(r.normal_force_n / G0 * 1e3),
        "depth_mm": _nan_to_none(r.depth_m * 1e3),
        "first_depth_mm": _nan_to_none(r.first_depth_m * 1e3),
        "max_depth_mm": _nan_to_none(r.max_depth_m * 1e3),
        "max_force_g": _nan_to_none(r.max_force_n / G0 * 1e3),
        "contact_threshold_g": _nan_to_none(r.threshold_n / G0 * 1e3),
        "chi": _nan_to_none(r.chi),
        "force_bound_g": _nan_to_none(r.force_bound_n / G0 * 1e3),
        "loop_lag_max_ms": _nan_to_none(r.loop_lag_max_s * 1e3),
        "position_error_mm": _nan_to_none(p.position_error_m * 1e3),
        "axis_error_deg": _nan_to_none(math.degrees(p.axis_error_rad)),
        "note": r.note,
    }


def uncalibrated_warning(o: PalpationOptions) -> str | None:
    """The warning of a run without a calibration file (None with one)."""
    if o.calibration_path is not None:
        return None
    return (
        "no --calibration: the model's ideal kinematics put the probe tip millimetres from "
        "where the robot is, so contacts, depths and stiffness are off (run bench + "
        "calibrate first)"
    )


async def run_palpation(o: PalpationOptions) -> dict[str, Any]:
    """Plan, palpate and write the outputs; returns the summary.

    A fault at a point (its controller's, or any hold of the service) ends the scan; the
    summary's ``fault`` names it and everything measured so far is written.
    """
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
            from continuum_wrench.daq.rig import load_scenario_text

            base = schema.loads_toml(load_scenario_text(scenario)[1], f"scenario {scenario}")
        tissue_load = {"kind": "tissue", "probe_length_m": plan.probe_length_m}
        tissue_load.update(plan.tissue_table)
        loads = base.get("load", [])
        if not isinstance(loads, list):
            raise BadValueError(
                f"scenario {scenario}: [load] must be an array of tables ([[load]])"
            )
        device = base.get("device", {})
        if not isinstance(device, Mapping):
            raise BadValueError(f"scenario {scenario}: [device] must be a table")
        # on real time the board's watchdog must tolerate the host stalls the session does
        # (2 s; its default, 50 ms, faulted HOST_HEARTBEAT_LOST on a loaded machine)
        device = {"host_heartbeat_timeout_s": SIM_HOST_HEARTBEAT_S, **device}
        scenario = {**base, "device": device, "load": [*loads, tissue_load]}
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
            # the press decides from the samples whatever their age (PressController), so
            # on a simulated rig sharing a loaded machine a loop up to SIM_STALE_AFTER_S
            # behind slows the scan down instead of holding it (LOOP_OVERRUN at 2 s)
            **({"stale_after_s": SIM_STALE_AFTER_S} if is_simulated(o.backend_url) else {}),
        )
    )
    model = session.model
    start = np.radians(np.asarray(o.start_psi_deg, float))
    points = await asyncio.to_thread(plan_scan, model, plan, start)
    results = [
        PointResult(p, status="not_run" if p.reachable else "unreachable", note=p.reason)
        for p in points
    ]
    show = sys.stderr.isatty() if o.progress is None else o.progress
    fault: dict[str, Any] | None = None
    if not o.dry_run and any(p.reachable for p in points):
        async with session:
            first = True
            for k, pp in enumerate(points):
                if not pp.reachable:
                    _event(session, "PALPATE_SKIP", f"point {k}: {pp.reason}", "warn")
                    continue
                progress_line(f"palpate: point {k + 1}/{len(points)}", show)
                svc = session.service
                assert svc is not None
                try:
                    why = await _goto_standoff(session, plan, pp, first)
                    first = False
                    if why:
                        _mark_faulted(results[k], "PALPATE_NO_SAFE_MOVE", why)
                    elif svc.holding:
                        _mark_faulted(results[k], "MOTION_HELD", _held_text(session))
                    else:
                        results[k] = await _palpate_point(session, plan, pp)
                except ContinuumWrenchError as exc:  # a move aborted, the link was lost
                    if svc.holding:  # a move the service's hold aborted: name the hold
                        _mark_faulted(results[k], "MOTION_HELD", _held_text(session))
                    else:
                        _mark_faulted(results[k], "PALPATE_FAILED", f"{type(exc).__name__}: {exc}")
                r = results[k]
                _event(session, "PALPATE_POINT", json.dumps(_event_record(r)))
                if r.fault is not None:
                    fault = {
                        "point": k,
                        "code": r.fault[0],
                        "text": r.fault[1],
                        "max_depth_mm": _nan_to_none(r.max_depth_m * 1e3),
                        "depth_limit_mm": plan.depth_limit_m * 1e3,
                        "max_force_g": _nan_to_none(r.max_force_n / G0 * 1e3),
                        "force_limit_g": plan.force_limit_n / G0 * 1e3,
                    }
                    _event(session, "PALPATE_FAULT", r.fault[1], "error")
                    break
        progress_line("", show)
    summary = _write(o, plan, model, results)
    summary["fault"] = fault
    warn = uncalibrated_warning(o)
    summary["calibrated"] = warn is None
    summary["warnings"] = [warn] if warn else []
    (out / "palpation.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _event(session: Session, code: str, text: str, level: str = "info") -> None:
    """An ``/events`` record, if the loop still runs (a fault may have stopped it)."""
    with contextlib.suppress(ContinuumWrenchError):
        session.event(code, text, level)


async def _goto_standoff(session: Session, plan: PalpationPlan, pp: PointPlan, first: bool) -> str:
    """Move to the point's standoff pose the planned way (``_plan_way``); the first move
    starts where the robot is, so its clearance is checked now. "" when there, else why
    not (nothing moved)."""
    assert pp.psi_standoff is not None
    model = session.model
    if pp.path_psi and not first:
        session.event(
            "PALPATE_PATH",
            f"point {pp.index}: smoothed path {pp.path_length_m * 1e3:.1f} mm at retract "
            f"{pp.path_retract_m * 1e3:.1f} mm, max curvature {pp.path_kappa_max:.1f} 1/m "
            f"(bound met: {pp.path_feasible})",
        )
        q_path = model.joint_values(np.array(pp.path_psi))
        await _stream(session, q_path, 1.875 * pp.path_length_m / plan.path_speed_m_s + 0.2)
        return ""
    via = list(pp.move_via) or [pp.psi_standoff]
    if first:
        assert session.backend is not None
        here = model.configuration(np.asarray(session.backend.device.positions_m, float))
        need = min_clearance_m(plan)
        if sweep_clearance(model, plan, here, pp.psi_standoff) >= need:
            via = [pp.psi_standoff]
        elif len(via) < 2 or sweep_clearance(model, plan, here, via[0]) < need:
            return (
                f"no way from the robot's pose to point {pp.index} keeps the probe "
                f"{need * 1e3:.1f} mm clear of the tissue: nothing moved"
            )
    session.event(
        "PALPATE_PATH",
        f"point {pp.index}: configuration-space move{'s' if len(via) > 1 else ''}"
        + (" through the park pose over the apex" if len(via) > 1 else ""),
    )
    for psi in via:
        await session.move_to(psi, _move_duration(session, plan, psi))
    return ""


def _move_duration(session: Session, plan: PalpationPlan, psi: np.ndarray) -> float:
    """A configuration-space move at half the fastest the actuator limits allow (at least
    ``move_duration_s``): the service's moves follow the wall clock, so after a stall of the
    host the next setpoint jumps ahead, and at full speed a 0.1 s stall is more than the
    board's 1 mm following-error limit (a fault seen on a loaded machine)."""
    from continuum_wrench.daq.motion import plan_move

    assert session.backend is not None
    model = session.model
    last = session.backend.last_setpoints_m or session.backend.device.positions_m
    start = model.configuration(np.asarray(last, float))
    limits = session.backend.config.limits
    assert limits is not None
    fastest = plan_move(
        model, start, psi, limits.velocity_max_m_s, limits.acceleration_max_m_s2, None
    ).duration_s
    return max(MOVE_SLOWDOWN * fastest, plan.move_duration_s)


def detect(results: Sequence[PointResult]) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """(the high-stiffness region or None, the detection record with its reason).

    Claimed only from at least DETECT_MIN_POINTS valid points, when the maximum is a clear
    outlier of the others (module doc)."""
    ok = [r for r in results if r.status == "measured" and math.isfinite(r.stiffness_n_m)]
    info: dict[str, Any] = {"claimed": False, "valid_points": len(ok), "reason": ""}
    if len(ok) < DETECT_MIN_POINTS:
        info["reason"] = (
            f"{len(ok)} valid measured point(s): a detection needs at least {DETECT_MIN_POINTS}"
        )
        return None, info
    k = np.array([r.stiffness_n_m for r in ok])
    kb = np.array([r.stiffness_bound_n_m for r in ok])
    xy = np.array([r.plan.xy_m for r in ok])
    i = int(np.argmax(k))
    rest = np.delete(k, i)
    med = float(np.median(rest))
    mad = 1.4826 * float(np.median(np.abs(rest - med)))
    scale = max(mad, DETECT_RELATIVE_FLOOR * abs(med), float(np.median(kb)))
    score = (float(k[i]) - med) / scale if scale > 0 else math.inf
    info.update(
        outlier_score=score,
        outlier_needed=DETECT_SIGMAS,
        max_stiffness_n_m=float(k[i]),
        median_of_rest_n_m=med,
        scale_n_m=scale,
    )
    if not score >= DETECT_SIGMAS:
        info["reason"] = (
            f"the largest stiffness {k[i]:.0f} N/m is {score:.1f} scales above the median of "
            f"the others ({med:.0f} N/m, scale {scale:.0f} N/m): not a clear outlier "
            f"(needs {DETECT_SIGMAS:g})"
        )
        return None, info
    thresh = med + 0.5 * (float(k[i]) - med)
    sel = k >= thresh
    w = k[sel] - med + 1e-12
    centre = (xy[sel] * w[:, None]).sum(axis=0) / w.sum()
    info.update(claimed=True, reason=f"the largest stiffness is {score:.1f} scales above the rest")
    return {
        "threshold_n_m": thresh,
        "points": int(sel.sum()),
        "centre_m": centre.tolist(),
        "max_point_m": xy[i].tolist(),
        "max_point": ok[i].plan.index,
        "max_stiffness_n_m": float(k[i]),
        "median_stiffness_n_m": float(np.median(k)),
    }, info


def _spacing(xy: np.ndarray) -> float:
    if len(xy) < 2:
        return 0.0
    d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    d[d == 0] = np.inf
    return float(np.min(d))


def coverage(plan: PalpationPlan, results: Sequence[PointResult]) -> dict[str, Any]:
    """How much of the footprint the plan covers: every point stands for one grid cell
    (``cell_area_m2``); planned, reachable and validly measured areas against the area
    of the footprint (pi a b)."""
    a, b, _ = plan.tissue.semi_axes_m
    foot = math.pi * a * b
    cell = plan.cell_area_m2

    def area(n: int) -> float:
        return n * cell

    n_reach = sum(r.plan.reachable for r in results)
    n_meas = sum(r.status == "measured" for r in results)
    return {
        "footprint_area_mm2": foot * 1e6,
        "cell_area_mm2": cell * 1e6,
        "planned_area_mm2": area(len(results)) * 1e6,
        "reachable_area_mm2": area(n_reach) * 1e6,
        "measured_area_mm2": area(n_meas) * 1e6,
        "reachable_fraction_of_footprint": area(n_reach) / foot,
        "measured_fraction_of_footprint": area(n_meas) / foot,
    }


_CSV_COLUMNS = (
    "point", "x_mm", "y_mm", "px_m", "py_m", "pz_m", "nx", "ny", "nz", "reachable",
    "contact", "stiffness_n_m", "normal_force_g", "depth_mm", "chi",
    "true_stiffness_n_m", "note",
    # added with the safety and validity rules (issue 13): keep the ones above first
    "status", "force_bound_g", "stiffness_bound_n_m", "measured_stiffness_n_m",
    "first_depth_mm", "max_depth_mm", "max_force_g", "contact_threshold_g",
    "position_error_mm", "axis_error_deg",
)  # fmt: skip


def _fmt(v: float, digits: int) -> str:
    return f"{v:.{digits}f}"


def _write(
    o: PalpationOptions, plan: PalpationPlan, model: Any, results: list[PointResult]
) -> dict[str, Any]:
    out = Path(o.out_dir)
    t = plan.tissue
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_CSV_COLUMNS)
    for r in results:
        p = r.plan
        if not math.isfinite(r.chi) and p.psi_standoff is not None:
            est = model.estimate_wrench(p.psi_standoff, np.zeros(model.n_joints))
            r.chi = float(model.performance_index(p.psi_standoff))
            r.force_bound_n = float(est.error_bound()[0])
        g = 1e3 / G0
        w.writerow(
            [
                p.index, f"{p.xy_m[0] * 1e3:.3f}", f"{p.xy_m[1] * 1e3:.3f}",
                *(f"{v:.6f}" for v in p.surface_m), *(f"{v:.6f}" for v in p.normal),
                int(p.reachable), int(r.contact), _fmt(r.stiffness_n_m, 3),
                _fmt(r.normal_force_n * g, 3), _fmt(r.depth_m * 1e3, 4), _fmt(r.chi, 4),
                f"{float(t.stiffness_at(p.xy_m)):.3f}", r.note.replace("\n", " "),
                r.status, _fmt(r.force_bound_n * g, 3), _fmt(r.stiffness_bound_n_m, 3),
                _fmt(r.measured_stiffness_n_m, 3), _fmt(r.first_depth_m * 1e3, 4),
                _fmt(r.max_depth_m * 1e3, 4), _fmt(r.max_force_n * g, 3),
                _fmt(r.threshold_n * g, 3), _fmt(p.position_error_m * 1e3, 4),
                _fmt(math.degrees(p.axis_error_rad), 3),
            ]
        )  # fmt: skip
    (out / "stiffness_map.csv").write_text(buf.getvalue(), encoding="utf-8")
    files = ["stiffness_map.csv"]
    det, detection = detect(results)
    xy = np.array([r.plan.xy_m for r in results])
    nod = np.asarray(t.nodule_center_m)
    statuses = [r.status for r in results]
    summary: dict[str, Any] = {
        "points": len(results),
        "reachable": sum(r.plan.reachable for r in results),
        "measured": statuses.count("measured"),
        "status_counts": {s: statuses.count(s) for s in dict.fromkeys(statuses)},
        "depth_limit_mm": plan.depth_limit_m * 1e3,
        "force_limit_g": plan.force_limit_n / G0 * 1e3,
        "nodule_true_centre_m": nod.tolist(),
        "nodule_radius_m": t.nodule_radius_m,
        "detected": det,
        "detection": detection,
        "over_nodule": None,
        "paths_within_curvature_bound": all(r.plan.path_feasible for r in results),
        "coverage": coverage(plan, results),
        "results": [_event_record(r) for r in results],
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
