"""``continuum-wrench bench``: Experiment I (calibration weights) run and report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import add_args, add_experiment_args

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="Experiment I: calibration-weight bench run and its error statistics",
        description="The paper's Experiment I: known weights at the probe tip in a few "
        "configurations, sensed against applied wrench.",
    )
    bsub = p.add_subparsers(dest="bench_command", metavar="WHAT", required=True)

    rep = bsub.add_parser(
        "report",
        help="error statistics of a results.csv (also one typed by hand)",
        description="Mean and standard deviation (ddof 1) of sensed - applied over all force "
        "components (g) and all moment components (mN m), per component and per "
        "configuration, RMS, max |error| and 3-sigma outliers.",
    )
    rep.add_argument("results", type=Path, metavar="results.csv")
    rep.add_argument("--json", action="store_true", help="print one JSON object")
    rep.set_defaults(handler=run_report)

    run = bsub.add_parser(
        "run",
        help="run the bench plan on a backend: move, settle, tare, load, average, record",
        description="For each configuration of the plan: move there, settle, tare, then for "
        "each load apply it (automatically on a simulated backend; on a real rig the "
        "operator is prompted), average the sensed wrench over a window and record. Writes "
        "results.csv, steps.csv, report.md, PNG plots and bench.mcap into --out.",
    )
    run.add_argument(
        "--plan", type=Path, metavar="plan.toml", help="bench plan (default: the paper's)"
    )
    add_experiment_args(
        run,
        calibration={"metavar": "cal.toml", "help": "load-cell + kinematics calibration"},
        scenario={
            "metavar": "FILE",
            "help": "simulated rig scenario ([plant], [device]; sim only)",
        },
        force=True,
    )
    enable = "allow moving a real (non-simulated) rig"
    add_args(run, "enable_motion", "json", "quiet", enable_motion=enable)
    run.set_defaults(handler=run_bench)


def run_report(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import print_json
    from continuum_wrench.experiments.report import error_stats, read_results

    rows = read_results(args.results)
    stats = error_stats(rows)
    if args.json:
        print_json(stats)
        return 0
    f, m = stats["force"], stats["moment"]
    print(f"{stats['n_rows']} rows, {len(stats['configs'])} configuration(s)")
    print(
        f"force  error: mean {_n(f['mean_g'])} g, std {_n(f['std_g'])} g, RMS "
        f"{_n(f['rms_g'])} g, max |e| {_n(f['max_abs_g'])} g"
    )
    print(
        f"moment error: mean {_n(m['mean_mNm'])} mN m, std {_n(m['std_mNm'])} mN m, RMS "
        f"{_n(m['rms_mNm'])} mN m, max |e| {_n(m['max_abs_mNm'])} mN m"
    )
    for name, s in stats["components"].items():
        u = "g" if name.startswith("f") else "mNm"
        print(f"  {name}: mean {_n(s[f'mean_{u}'])}  std {_n(s[f'std_{u}'])}  ({u})")
    for label, s in stats["configs"].items():
        print(
            f"  config {label}: force mean {_n(s['force']['mean_g'])} std "
            f"{_n(s['force']['std_g'])} g; moment mean {_n(s['moment']['mean_mNm'])} std "
            f"{_n(s['moment']['std_mNm'])} mN m"
        )
    for o in stats["outliers"]:
        key = "error_g" if "error_g" in o else "error_mNm"
        print(
            f"  outlier: row {o['row']} (line {o['line']}) config {o['config']} load "
            f"{o['load_g']:g} g {o['component']} {o[key]:+.3f} ({o['sigmas']:+.1f} sigma)"
        )
    return 0


def _n(v: float | None) -> str:
    return "nan" if v is None else f"{v:+.3f}"


def run_bench(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import experiment_options, print_json
    from continuum_wrench.experiments.bench import BenchOptions, load_plan, run_bench_sync

    options = BenchOptions(
        load_plan(args.plan), force_calibration=args.force, **experiment_options(args)
    )
    summary = run_bench_sync(options)
    if args.json:
        print_json(summary)
    else:
        f, m = summary["stats"]["force"], summary["stats"]["moment"]
        print(
            f"{summary['stats']['n_rows']} loads: force error mean {_n(f['mean_g'])} g std "
            f"{_n(f['std_g'])} g; moment error mean {_n(m['mean_mNm'])} mN m std "
            f"{_n(m['std_mNm'])} mN m"
        )
        print(f"wrote {', '.join(summary['files'])} in {args.out}")
    return 0
