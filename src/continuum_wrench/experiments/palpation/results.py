"""What a point measured and what the scan found (package doc: validity, detection)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from continuum_wrench.constants import G0
from continuum_wrench.estimation.ik import probe_pose
from continuum_wrench.experiments.palpation.plan import PalpationPlan, PointPlan
from continuum_wrench.experiments.palpation.press import MIN_BASELINE_M, PressController

__all__ = ["PointResult", "coverage", "detect", "point_result"]

#: detection: valid points needed, and the outlier test (package doc)
DETECT_MIN_POINTS = 3
DETECT_SIGMAS = 4.0
DETECT_RELATIVE_FLOOR = 0.05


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
    """What a finished :class:`PressController` measured (package doc: validity)."""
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


def detect(results: Sequence[PointResult]) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """(the high-stiffness region or None, the detection record with its reason).

    Claimed only from at least DETECT_MIN_POINTS valid points, when the maximum is a clear
    outlier of the others (package doc)."""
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
