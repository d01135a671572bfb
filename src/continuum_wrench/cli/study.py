"""``continuum-wrench study``: studies of the estimator against a model-independent truth."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import (
    add_args,
    non_negative_int,
    out_dir,
    positive_float,
    positive_int,
    print_json,
)

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser("study", help="studies of the estimator against a Cosserat-rod truth")
    ssub = p.add_subparsers(dest="study_command", metavar="WHAT", required=True)
    f = ssub.add_parser(
        "fidelity",
        help="the paper's estimator against the Cosserat truth: grid and Experiment I bench",
        description="Estimate tip wrenches from the backbone forces of a static Cosserat-rod "
        "model of the Table II robot (ideal and corrected estimator; docs/cosserat.md) over a "
        "grid of configurations and probe loads, and run the Experiment I bench on the "
        "Cosserat plant. Writes fidelity.csv, bench.csv, summary.json, report.md and PNGs.",
    )
    f.add_argument("--out", type=Path, default=Path("fidelity"), metavar="DIR")
    f.add_argument("--configs", type=positive_int, default=None, metavar="N",
                   help="configurations in the grid (default 40; 6 with --quick)")  # fmt: skip
    f.add_argument("--loads-per-config", type=positive_int, default=None, metavar="M",
                   help="probe loads per configuration (default 8; 3 with --quick)")  # fmt: skip
    f.add_argument("--max-load-g", type=positive_float, default=50.0, metavar="G")
    f.add_argument("--probe-length-m", type=positive_float, default=0.025, metavar="M")
    f.add_argument("--seed", type=non_negative_int, default=0)
    f.add_argument("--no-gravity", action="store_true", help="truth without gravity")
    f.add_argument("--no-bench", action="store_true", help="skip the Experiment I bench part")
    f.add_argument("--steps-per-segment", type=positive_int, default=10, metavar="K")
    f.add_argument("--axial-stiffness-scale", type=positive_float, default=1.0, metavar="S",
                   help="multiplies the backbones' E A (large: inextensible)")  # fmt: skip
    f.add_argument("--torsional-stiffness-scale", type=positive_float, default=1.0,
                   metavar="S", help="multiplies the composite G J")  # fmt: skip
    f.add_argument("--tau-error-g", type=positive_float, default=0.5, metavar="G",
                   help="load-cell error per channel for eq. (22) (default 0.5 g)")  # fmt: skip
    f.add_argument("--quick", action="store_true", help="a small grid (seconds)")
    add_args(f, "json", "quiet")
    f.set_defaults(handler=run_fidelity)


def run_fidelity(args: argparse.Namespace) -> int:
    from continuum_wrench.constants import GRAM_FORCE_N
    from continuum_wrench.experiments.fidelity import MODELS, PAPER, FidelityOptions, write_study
    from continuum_wrench.progress import Progress

    kw: dict[str, Any] = {
        "max_load_g": args.max_load_g,
        "probe_length_m": args.probe_length_m,
        "gravity": not args.no_gravity,
        "seed": args.seed,
        "tau_error_n": args.tau_error_g * GRAM_FORCE_N,
        "steps_per_segment": args.steps_per_segment,
        "axial_stiffness_scale": args.axial_stiffness_scale,
        "torsional_stiffness_scale": args.torsional_stiffness_scale,
        "bench": not args.no_bench,
    }
    if args.configs is not None:
        kw["n_configs"] = args.configs
    if args.loads_per_config is not None:
        kw["loads_per_config"] = args.loads_per_config
    opts = FidelityOptions.quick(**kw) if args.quick else FidelityOptions(**kw)
    out = out_dir(args.out)
    with Progress("study", unit="configurations", quiet=args.quiet) as bar:
        summary = write_study(opts, out, bar)
    if args.json:
        print_json(summary)
        return 0
    g = summary["grid"]
    print(f"grid: {g['n_configs']} configurations, {g['n_loads']} loads (tared errors)")
    for k in MODELS:
        f, m = g[k]["tared_force_g"], g[k]["tared_moment_mnm"]
        print(
            f"  {k:<10} force {f['mean']:+7.2f} +- {f['std']:6.2f} g (median |e| "
            f"{f['median_abs']:.2f})   moment {m['mean']:+7.2f} +- {m['std']:6.2f} mN m "
            f"(median |e| {m['median_abs']:.2f})   within eq. 22: "
            f"{100 * g[k]['within_eq22_tared']:.0f} %"
        )
    b = summary["bench"]
    if b is not None:
        print("bench (Experiment I plan on the Cosserat plant):")
        for k in ("ideal", "corrected", "calibrated"):
            if k in b:
                f, m = b[k]["force_g"], b[k]["moment_mnm"]
                print(
                    f"  {k:<10} force {f['mean']:+7.2f} +- {f['std']:6.2f} g   "
                    f"moment {m['mean']:+7.2f} +- {m['std']:6.2f} mN m"
                )
        if b["calibration"] != "fitted":
            print(f"  calibrated: {b['calibration']}")
    print(
        f"paper: force {PAPER['force_mean_g']:+.2f} +- {PAPER['force_std_g']:.2f} g, "
        f"moment {PAPER['moment_mean_mnm']:+.2f} +- {PAPER['moment_std_mnm']:.2f} mN m"
    )
    print(f"wrote {out / 'report.md'} (and CSV, JSON, PNGs in {out})")
    return 0
