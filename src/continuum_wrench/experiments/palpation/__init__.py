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

from continuum_wrench.experiments.palpation.plan import (
    DEFAULT_SCAN_TOML,
    PalpationOptions,
    PalpationPlan,
    load_scan_plan,
    plan_scan,
)

# also importable from here, as before the split (the CLI, the tests)
from continuum_wrench.experiments.palpation.plan import PointPlan as PointPlan
from continuum_wrench.experiments.palpation.plan import min_clearance_m as min_clearance_m
from continuum_wrench.experiments.palpation.plan import parse_scan_plan as parse_scan_plan
from continuum_wrench.experiments.palpation.plan import sweep_clearance as sweep_clearance
from continuum_wrench.experiments.palpation.plan import within_tolerances as within_tolerances
from continuum_wrench.experiments.palpation.press import PressController
from continuum_wrench.experiments.palpation.press import _Stream as _Stream
from continuum_wrench.experiments.palpation.results import PointResult as PointResult
from continuum_wrench.experiments.palpation.results import detect as detect
from continuum_wrench.experiments.palpation.results import point_result as point_result
from continuum_wrench.experiments.palpation.run import run_palpation, run_palpation_sync
from continuum_wrench.experiments.palpation.run import uncalibrated_warning as uncalibrated_warning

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
