"""``continuum-wrench index``: the performance index chi (eq. 23) and design charts."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.cli._common import (
    add_args,
    add_model_args,
    finite_float,
    float_list,
    grid,
    load_model,
    out_dir,
    positive_float,
    print_json,
    psi_rad,
)

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser("index", help="performance index chi (eq. 23) and design charts")
    isub = p.add_subparsers(dest="index_command", metavar="WHAT", required=True)

    at = isub.add_parser("at", help="chi at one configuration")
    add_args(at, "psi_deg")
    at.add_argument(
        "--length-unit",
        type=positive_float,
        default=1.0,
        metavar="M",
        help="length unit in metres (default 1; 1e-3 as the paper's Fig. 4)",
    )
    add_model_args(at)
    at.add_argument("--json", action="store_true", help="print one JSON object")
    at.set_defaults(handler=run_at)

    mp = isub.add_parser("map", help="chi over a grid of two variables (Fig. 4a), CSV + PNG")
    mp.add_argument(
        "--robot",
        choices=("single", "reference"),
        default="single",
        help="single: Table II segment 1 alone (default); reference: Table II",
    )
    mp.add_argument("--config", type=Path, metavar="FILE", help="robot TOML (overrides --robot)")
    rest = "configuration for the variables not on the axes (default straight)"
    add_args(mp, "psi_deg", psi_deg={"required": False, "help": rest})
    mp.add_argument("--x", default="theta1", help="x variable (default theta1)")
    mp.add_argument("--y", default="delta1", help="y variable (default delta1)")
    mp.add_argument("--x-range-deg", type=grid, default=(0.0, 89.0, 90), metavar="LO,HI,N")
    mp.add_argument("--y-range-deg", type=grid, default=(-180.0, 180.0, 73), metavar="LO,HI,N")
    mp.add_argument(
        "--length-unit",
        type=positive_float,
        default=None,
        metavar="M",
        help="length unit in metres (default 1e-3 for single, 1 otherwise)",
    )
    mp.add_argument("--out", type=Path, default=Path("index_map"), metavar="DIR")
    mp.add_argument("--json", action="store_true", help="print a JSON summary")
    mp.set_defaults(handler=run_map)

    ds = isub.add_parser("design", help="chi against theta_1L for several L/r (Fig. 4b)")
    ds.add_argument(
        "--ratios",
        type=float_list,
        default=[5, 10, 25, 50],
        metavar="LIST",
        help="L/r ratios (default 5,10,25,50)",
    )
    ds.add_argument(
        "--radius-m",
        type=positive_float,
        default=3.0e-3,
        help="pitch radius r in metres (default 3e-3)",
    )
    ds.add_argument("--theta-range-deg", type=grid, default=(0.0, 89.0, 90), metavar="LO,HI,N")
    ds.add_argument("--delta-deg", type=finite_float, default=0.0)
    ds.add_argument("--length-unit", type=positive_float, default=1e-3, metavar="M")
    ds.add_argument("--out", type=Path, default=Path("index_design"), metavar="DIR")
    ds.add_argument("--json", action="store_true", help="print a JSON summary")
    ds.set_defaults(handler=run_design)


def run_at(args: argparse.Namespace) -> int:
    model = load_model(args)
    psi = psi_rad(model, args.psi_deg)
    d = model.index_details(psi, length_unit=args.length_unit)
    out = {
        "chi": float(d["chi"]),
        "condition": float(d["condition"]),
        "force_norm": float(d["force_norm"]),
        "moment_norm": float(d["moment_norm"]),
        "length_unit_m": args.length_unit,
        "psi_deg": args.psi_deg,
        "robot": model.name,
        "n_segments": model.n_segments,
        "corrected": model.corrected,
    }
    if args.json:
        print_json(out)
        return 0
    print(
        f"robot        {model.name} ({model.n_segments} segments"
        f"{', corrected' if model.corrected else ''})"
    )
    print(f"psi [deg]    {' '.join(f'{v:g}' for v in args.psi_deg)}")
    print(f"chi          {out['chi']:.4f}   (eq. 23, length unit {args.length_unit:g} m)")
    print(f"condition    {out['condition']:.4g}   (kappa_1 of J_nx^T in that unit)")
    print(f"force rows   {out['force_norm']:.4f}   ||(J_nx^T)^+ J_nq^T||_F, force part")
    print(f"moment rows  {out['moment_norm']:.4f}   moment part (per length unit)")
    return 0


def run_map(args: argparse.Namespace) -> int:
    from continuum_wrench.estimation import RobotModel
    from continuum_wrench.experiments import design, plots

    if args.config:
        model = RobotModel.from_toml(args.config)
    elif args.robot == "single":
        model = design.single_segment_robot()
    else:
        model = RobotModel.reference()
    unit = args.length_unit or (1e-3 if model.n_segments == 1 and not args.config else 1.0)
    base = (
        psi_rad(model, args.psi_deg)
        if args.psi_deg
        else np.array([np.pi / 2, 0.0] * model.n_segments)
    )
    xs = np.linspace(*args.x_range_deg)
    ys = np.linspace(*args.y_range_deg)
    m = design.index_map(model, base, args.x, args.y, xs, ys, unit)
    out = out_dir(args.out)
    csv_path = out / "chi_map.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"{args.x}_deg", f"{args.y}_deg", "chi"])
        for j, y in enumerate(ys):
            for i, x in enumerate(xs):
                w.writerow([f"{x:.6g}", f"{y:.6g}", f"{m.chi[j, i]:.8g}"])
    png = plots.plot_index_map(m, out / "chi_map.png", f"performance index, {model.name}")
    lo, hi = plots.finite_range(m.chi)
    summary = {
        "csv": csv_path,
        "png": png,
        "chi_min": lo,
        "chi_max": hi,
        "length_unit_m": unit,
        "points": int(m.chi.size),
    }
    if args.json:
        print_json(summary)
    else:
        print(f"chi over {args.x} x {args.y} ({m.chi.size} points): {lo:.4f} .. {hi:.4f}")
        print(f"wrote {csv_path}\nwrote {png}")
    return 0


def run_design(args: argparse.Namespace) -> int:
    from continuum_wrench.experiments import design, plots

    thetas = np.linspace(*args.theta_range_deg)
    c = design.design_chart(
        np.array(args.ratios), thetas, args.radius_m, args.delta_deg, args.length_unit
    )
    out = out_dir(args.out)
    csv_path = out / "design_chart.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["l_over_r", "theta_1l_deg", "chi"])
        for ratio, row in zip(c.ratios, c.chi, strict=True):
            for th, chi in zip(thetas, row, strict=True):
                w.writerow([f"{ratio:g}", f"{th:.6g}", f"{chi:.8g}"])
    png = plots.plot_design_chart(
        c, out / "design_chart.png", f"design chart, r = {args.radius_m * 1e3:g} mm"
    )
    at45 = {
        f"{r:g}": float(np.interp(45.0, thetas, row))
        for r, row in zip(c.ratios, c.chi, strict=True)
    }
    summary = {
        "csv": csv_path,
        "png": png,
        "chi_at_theta_45deg": at45,
        "length_unit_m": args.length_unit,
    }
    if args.json:
        print_json(summary)
    else:
        for r, v in at45.items():
            print(f"L/r = {r:>5}: chi(theta_1L = 45 deg) = {v:.4f}")
        print(f"wrote {csv_path}\nwrote {png}")
    return 0
