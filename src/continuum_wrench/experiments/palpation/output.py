"""The scan's outputs (package doc: outputs): ``stiffness_map.csv``, ``palpation.json`` and
the maps.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.constants import G0
from continuum_wrench.experiments.palpation.plan import PalpationOptions, PalpationPlan
from continuum_wrench.experiments.palpation.results import (
    PointResult,
    _event_record,
    _spacing,
    coverage,
    detect,
)

__all__ = ["write_outputs"]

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


def write_outputs(
    o: PalpationOptions, plan: PalpationPlan, model: Any, results: list[PointResult]
) -> dict[str, Any]:
    """Write ``stiffness_map.csv``, ``palpation.json`` and the plots; returns the summary."""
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
