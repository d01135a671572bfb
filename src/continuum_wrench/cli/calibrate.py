"""``continuum-wrench calibrate``: fit kinematic corrections and load-cell gains to bench data."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def _names(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return items


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit kappa_t, theta_tc (eqs. 25-26) and load-cell gain/offset to bench data",
        description="Nonlinear least squares on a bench run's data (its output directory or "
        "bench.mcap): the kinematic corrections per segment and the per-channel load-cell "
        "gain and offset, or a chosen subset. Reports parameter uncertainties and the "
        "error statistics before and after, on the fitted and on held-out configurations, "
        "and writes a calibration file that run, replay and bench accept (--calibration).",
    )
    p.add_argument("--from", dest="source", type=Path, required=True, metavar="DIR_or_MCAP")
    p.add_argument("--out", type=Path, required=True, metavar="cal.toml")
    p.add_argument(
        "--fit",
        type=_names,
        default=["kappa", "theta_c", "gain"],
        metavar="LIST",
        help="parameter groups: kappa, theta_c, gain, offset, or 'kinematics' "
        "(default kappa,theta_c,gain; offsets need untared residuals, see docs)",
    )
    p.add_argument(
        "--holdout",
        type=_names,
        default=None,
        metavar="CONFIGS",
        help="configuration names kept out of the fit (default: the last one)",
    )
    p.add_argument(
        "--shape",
        choices=("smooth", "dead_band"),
        default="smooth",
        help="correction shape of eq. 25 (default smooth: no dead band)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import print_json
    from continuum_wrench.errors import InputError
    from continuum_wrench.experiments.calibration_io import (
        calibration_text,
        load_bench_data,
        run_calibration,
    )

    groups: list[str] = []
    for g in args.fit:
        groups += ["kappa", "theta_c"] if g == "kinematics" else [g]
    data = load_bench_data(args.source)
    fit, summary = run_calibration(data, groups, args.holdout, args.shape)
    note = (
        f"from {summary['source']}; fitted on {', '.join(summary['fitted_configs'])}"
        f"; held out: {', '.join(summary['held_out_configs']) or 'none'}"
    )
    try:
        args.out.write_text(calibration_text(data.calibration, fit, note), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write {args.out}: {exc}") from exc
    summary["out"] = str(args.out)
    if args.json:
        print_json(summary)
        return 0
    print(f"fit {', '.join(summary['fit'])} ({summary['message']})")
    for name, v in summary["parameters"].items():
        if name.startswith(("kappa", "theta_c")):
            unit = " deg" if name.startswith("theta_c") else ""
            print(f"  {name} = {v['value']:.5g} +- {v['std']:.2g}{unit}")
    for when in ("before", "after"):
        for part in ("fitted", "held_out"):
            s = summary[when][part]
            if s is None:
                continue
            print(
                f"  {when:6s} {part:8s}: force std {s['force']['std_g']:.3f} g, mean "
                f"{s['force']['mean_g']:+.3f} g; moment std {s['moment']['std_mNm']:.3f} mN m,"
                f" mean {s['moment']['mean_mNm']:+.3f} mN m"
            )
    print(f"wrote {args.out}")
    return 0
