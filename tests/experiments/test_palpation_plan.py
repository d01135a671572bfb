"""Palpation planning and reporting rules (pure): reachability within the task's tolerances,
the approach line along the normal, moves that stay clear of the tissue, the plan's keys,
and a detection claimed only from enough valid points."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from continuum_wrench.errors import BadValueError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.ik import IKResult, probe_pose
from continuum_wrench.experiments.palpation import (
    DEFAULT_SCAN_TOML,
    PointResult,
    detect,
    min_clearance_m,
    parse_scan_plan,
    plan_scan,
    sweep_clearance,
    within_tolerances,
)

MODEL = RobotModel.reference()
START = np.radians([50.0, 0.0, 50.0, 90.0, 50.0, 180.0])
TISSUE = """
[tissue]
center_m = [0.0415, -0.0518, 0.1332]
axis = [0.1152, 0.4924, -0.8627]
x_axis = [0.0, 1.0, 0.0]
"""


def _plan(palpation: str):
    return parse_scan_plan(tomllib.loads("[palpation]\n" + palpation + TISSUE))


def _ik(pos_mm: float, axis_deg: float, converged: bool = False) -> IKResult:
    return IKResult(np.zeros(6), converged, pos_mm * 1e-3, math.radians(axis_deg), 150, "x")


def test_reachable_within_the_task_tolerances():
    plan = _plan("points_m = [[0.0, -0.008]]")
    # the issue's "unreachable" point: 0.061 mm left
    assert within_tolerances(plan, _ik(0.061, 0.5))
    assert within_tolerances(plan, _ik(0.099, 2.9))
    assert not within_tolerances(plan, _ik(0.2, 0.1))
    assert not within_tolerances(plan, _ik(0.01, 4.0))
    assert within_tolerances(plan, _ik(5.0, 10.0, converged=True))
    tight = _plan("points_m = [[0.0, -0.008]]\nposition_tolerance_m = 0.00005")
    assert not within_tolerances(tight, _ik(0.061, 0.5))


def test_approach_line_follows_the_normal():
    plan = _plan("points_m = [[-0.010, -0.008], [0.005, -0.0055], [0.0, -0.008]]")
    points = plan_scan(MODEL, plan, START)
    assert all(p.reachable for p in points), [p.reason for p in points]
    for p in points:
        assert p.line_s is not None and p.line_psi is not None
        assert p.line_s[0] == pytest.approx(-plan.standoff_m)
        assert np.all(np.diff(p.line_s) > 0)
        tip, axis = probe_pose(MODEL, p.line_psi, plan.probe_length_m)
        rel = tip - p.surface_m
        assert np.allclose(-rel @ p.normal, p.line_s, atol=plan.position_tolerance_m)
        assert p.line_lateral_m < 0.1e-3  # between the vertices too (was up to 2 mm)
        assert np.degrees(np.arccos(np.clip(axis @ -p.normal, -1, 1))).max() < 3.0


def test_moves_keep_clear_of_the_tissue():
    plan = _plan("points_m = [[-0.010, -0.008], [0.005, -0.0055], [0.0, -0.008]]")
    points = plan_scan(MODEL, plan, START)
    need = min_clearance_m(plan)
    for p in points[1:]:
        if p.path_psi:
            tips, _ = probe_pose(MODEL, np.array(p.path_psi), plan.probe_length_m)
            assert plan.tissue.clearance_m(tips).min() >= need
        else:
            assert p.move_clearance_m >= need
    # the straight home pose to the first standoff directly sweeps the tip into the dome;
    # the planned way in goes through the park pose, clear of it
    home = np.array([math.pi / 2, 0.0] * 3)
    first = points[0]
    assert sweep_clearance(MODEL, plan, home, first.psi_standoff) < 0.0
    park, standoff = first.move_via
    assert sweep_clearance(MODEL, plan, home, park) >= need
    assert sweep_clearance(MODEL, plan, park, standoff) >= need


def test_plan_keys():
    plan = _plan("points_m = [[0.0, -0.008]]")
    assert plan.depth_limit_m == pytest.approx(0.7e-3)
    assert plan.force_limit_n == pytest.approx(0.050 * 9.80665)
    with pytest.raises(BadValueError, match="force_limit_g"):
        _plan("points_m = [[0.0, -0.008]]\nforce_limit_g = 3.0")
    with pytest.raises(BadValueError, match="not"):
        _plan("points_m = [[0.0, -0.008]]\ngrid = [2, 2]")
    with pytest.raises(BadValueError, match="grid_bounds_m"):
        _plan("grid = [2, 2]\ngrid_bounds_m = [[-0.03, 0.0], [-0.01, 0.0]]")
    grid = _plan("grid = [3, 2]\ngrid_bounds_m = [[-0.01, 0.01], [-0.01, 0.0]]")
    assert grid.points_xy_m.shape == (6, 2)
    assert grid.cell_area_m2 == pytest.approx(0.01 * 0.01)
    default = parse_scan_plan(tomllib.loads(DEFAULT_SCAN_TOML))
    assert default.points_xy_m.shape == (30, 2)
    x, y = default.points_xy_m.T
    assert (x.max() - x.min(), y.max() - y.min()) == pytest.approx((0.0175, 0.015))


def _result(xy, k, status="measured", bound=20.0) -> PointResult:
    from continuum_wrench.experiments.palpation import PointPlan

    pp = PointPlan(0, np.asarray(xy, float), np.zeros(3), np.array([0, 0, 1.0]), True)
    return PointResult(pp, status=status, stiffness_n_m=k, stiffness_bound_n_m=bound)


def test_detection_needs_three_valid_points_and_a_clear_outlier():
    two = [_result([0, 0], 150.0), _result([0.005, 0], 450.0)]
    det, info = detect(two)
    assert det is None and not info["claimed"] and "at least 3" in info["reason"]
    # an invalid reading is not a point for the detection, however high
    det, info = detect([*two, _result([0.01, 0], math.nan, status="invalid")])
    assert det is None and info["valid_points"] == 2
    clear = [*two, _result([0.01, 0], 220.0)]
    det, info = detect(clear)
    assert info["claimed"] and det is not None and det["max_point_m"] == [0.005, 0.0]
    # a maximum within the scatter of the others is no detection
    flat = [_result([i * 0.004, 0], k) for i, k in enumerate([150, 162, 141, 170, 155])]
    det, info = detect(flat)
    assert det is None and "not a clear outlier" in info["reason"]
    # nor one within the readings' eq. (22) bounds
    loose = [_result([i * 0.004, 0], k, bound=80.0) for i, k in enumerate([150, 150, 150, 400])]
    assert detect(loose)[0] is None


def test_a_point_that_senses_too_poorly_is_not_palpated():
    """Near a singular pose the estimate means nothing (a run read 245 N in free space at
    chi 5000): a point whose approach has chi > chi_max where contact can be (from the
    registration tolerance to the needed travel) is refused, and a line that gets there
    only past the needed travel ends early."""
    (p,) = plan_scan(MODEL, _plan("points_m = [[0.0005, 0.0]]"), START)  # chi 4 at -1 mm
    assert not p.reachable and "chi_max 2" in p.reason
    (p,) = plan_scan(MODEL, _plan("points_m = [[0.0005, 0.0]]\nchi_max = 100.0"), START)
    assert p.reachable and p.line_chi_max > 2.0
    plan = _plan("points_m = [[0.0075, -0.00375]]")  # chi 0.7 at the surface, 18 at +5 mm
    (p,) = plan_scan(MODEL, plan, START)
    assert p.reachable and p.line_chi_max <= 2.0
    assert plan.registration_tolerance_m + plan.depth_limit_m <= p.line_s[-1] < 5e-3
