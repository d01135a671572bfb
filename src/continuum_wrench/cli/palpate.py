"""``continuum-wrench palpate``: Experiment II, the palpation stiffness map."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import add_args, add_experiment_args, float_list

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser(
        "palpate",
        help="Experiment II: palpate a tissue surface, map its stiffness and chi",
        description="Palpation points on the tissue's upper surface with their normals; 5-DOF "
        "inverse kinematics (probe tip position, probe axis along the normal); approach until "
        "contact, press 0.5 mm past it (stiffness = normal-force increase / depth increase), "
        "retract; move between points along a continuous-curvature smoothed path that keeps "
        "clear of the tissue. A force above force_limit_g or a tip deeper than depth_m + "
        "depth_tolerance_m past contact is a fault: motion holds, the scan stops, the outputs "
        "are written and the exit status is 3. Writes stiffness_map.csv/.png, chi_map.png, "
        "palpation.json and palpation.mcap into --out.",
    )
    p.add_argument("--plan", type=Path, metavar="scan.toml", help="scan plan (default: built in)")
    add_experiment_args(
        p,
        calibration={"metavar": "cal.toml", "help": None},
        scenario={"metavar": "FILE", "help": "simulated rig scenario (sim only)"},
    )
    p.add_argument(
        "--start-psi-deg",
        type=float_list,
        default=[50.0, 0.0, 50.0, 90.0, 50.0, 180.0],
        metavar="LIST",
        help="IK seed for the first point (default: the pose the default dome is placed for)",
    )
    p.add_argument("--dry-run", action="store_true", help="plan only: reachability, paths, chi")
    add_args(p, "enable_motion", "json", "quiet")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from continuum_wrench.cli import EXIT_FAILED
    from continuum_wrench.cli._common import experiment_options, print_json
    from continuum_wrench.experiments.palpation import (
        PalpationOptions,
        load_scan_plan,
        run_palpation_sync,
        uncalibrated_warning,
    )

    options = PalpationOptions(
        load_scan_plan(args.plan),
        **experiment_options(args),
        start_psi_deg=args.start_psi_deg,
        dry_run=args.dry_run,
    )
    warning = uncalibrated_warning(options)
    if warning:  # before the scan: a user can still stop it
        print(f"continuum-wrench palpate: warning: {warning}", file=sys.stderr)
    summary = run_palpation_sync(options)
    if args.json:
        print_json(summary)
    else:
        _print_summary(summary, args.out)
    fault = summary.get("fault")
    if fault is None:
        return 0
    print(f"continuum-wrench palpate: error: {fault_line(summary)}", file=sys.stderr)
    return EXIT_FAILED


def fault_line(summary: dict[str, Any]) -> str:
    """The one line a faulted scan ends with: the point, the depth reached, the limits."""
    f = summary["fault"]
    rec = summary["results"][f["point"]]
    x, y = rec["xy_mm"]
    depth = f.get("max_depth_mm")
    reached = "no contact yet" if depth is None else f"{depth:.3f} mm past contact"
    force = f.get("max_force_g")
    text = " ".join(str(f["text"]).split())
    return (
        f"point {f['point']} at ({x:.1f}, {y:.1f}) mm faulted [{f['code']}]: {text}; reached "
        f"{reached} (limit {f['depth_limit_mm']:.3f} mm), "
        + (f"{force:.1f} g" if force is not None else "no force")
        + f" (limit {f['force_limit_g']:g} g); motion held, scan stopped, outputs in "
        f"{summary['out']}"
    )


def _print_summary(summary: dict[str, Any], out: Path) -> None:
    counts = ", ".join(f"{v} {k}" for k, v in summary["status_counts"].items())
    print(
        f"{summary['points']} points, {summary['reachable']} reachable, "
        f"{summary['measured']} measured validly ({counts})"
    )
    cov = summary["coverage"]
    print(
        f"coverage: {cov['measured_area_mm2']:.0f} mm^2 measured, "
        f"{cov['reachable_area_mm2']:.0f} mm^2 reachable of the "
        f"{cov['footprint_area_mm2']:.0f} mm^2 footprint"
    )
    det = summary.get("detected")
    if det is not None:
        c = det["centre_m"]
        n = summary["nodule_true_centre_m"]
        print(
            f"high-stiffness region centre ({c[0] * 1e3:.1f}, {c[1] * 1e3:.1f}) mm, max "
            f"{det['max_stiffness_n_m']:.0f} N/m; nodule at ({n[0] * 1e3:.1f}, {n[1] * 1e3:.1f})"
            f" mm: over the nodule: {summary.get('over_nodule')}"
        )
    else:
        print(f"no detection claimed: {summary['detection']['reason']}")
    print(f"wrote {', '.join(summary['files'])} in {out}")
