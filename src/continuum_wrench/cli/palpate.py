"""``continuum-wrench palpate``: Experiment II, the palpation stiffness map."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import float_list


def register(sub: Any) -> None:
    p = sub.add_parser(
        "palpate",
        help="Experiment II: palpate a tissue surface, map its stiffness and chi",
        description="Palpation points on the tissue's upper surface with their normals; 5-DOF "
        "inverse kinematics (probe tip position, probe axis along the normal); approach, "
        "probe 0.5 mm, stiffness = normal force / depth, retract; move between points along "
        "a continuous-curvature smoothed path. Writes stiffness_map.csv/.png, chi_map.png, "
        "palpation.json and palpation.mcap into --out.",
    )
    p.add_argument("--plan", type=Path, metavar="scan.toml", help="scan plan (default: built in)")
    p.add_argument("--backend", default="sim://", metavar="URL", help="default sim://")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--config", type=Path, metavar="FILE", help="robot TOML (default Table II)")
    p.add_argument("--calibration", type=Path, metavar="cal.toml")
    p.add_argument("--scenario", metavar="FILE", help="simulated rig scenario (sim only)")
    p.add_argument(
        "--start-psi-deg",
        type=float_list,
        default=[50.0, 0.0, 50.0, 90.0, 50.0, 180.0],
        metavar="LIST",
        help="IK seed for the first point (default: the pose the default dome is placed for)",
    )
    p.add_argument("--dry-run", action="store_true", help="plan only: reachability, paths, chi")
    p.add_argument("--enable-motion", action="store_true", help="allow moving a real rig")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import out_dir, print_json
    from continuum_wrench.experiments.palpation import (
        PalpationOptions,
        load_scan_plan,
        run_palpation_sync,
    )

    summary = run_palpation_sync(
        PalpationOptions(
            plan=load_scan_plan(args.plan),
            backend_url=args.backend,
            out_dir=out_dir(args.out),
            config_path=args.config,
            calibration_path=args.calibration,
            scenario=args.scenario,
            enable_motion=args.enable_motion,
            start_psi_deg=args.start_psi_deg,
            dry_run=args.dry_run,
        )
    )
    if args.json:
        print_json(summary)
        return 0
    print(
        f"{summary['points']} points, {summary['reachable']} reachable, "
        f"{summary['measured']} measured"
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
    print(f"wrote {', '.join(summary['files'])} in {args.out}")
    return 0
