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
    twist_pieces,
)

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser("study", help="studies of the estimator against a Cosserat-rod truth")
    ssub = p.add_subparsers(dest="study_command", metavar="WHAT", required=True)
    f = ssub.add_parser(
        "fidelity",
        help="every truth x every estimator: Experiment I through the simulated board, "
        "and a grid of configurations and loads",
        description="Every truth (arc; cosserat at hole_fit 0 and 1; rods) x every estimator "
        "(paper, twist): the Experiment I bench through the simulated board's device model "
        "(noise, 12-bit counts, gain errors, friction at 0.3 and 10 gf, window means), each "
        "estimator calibrated on C1 and C2 and evaluated on the held-out C3; and a grid of "
        "configurations x loads (sideways included) on each truth. Plus the first-order part "
        "(the paper's ideal and corrected estimator against the first-order Cosserat truth; "
        "docs/cosserat.md). Writes cases_*.csv, fidelity.csv, bench.csv, summary.json, "
        "report.md and PNGs. --json: {bench: [...], grid: [...], ...}.",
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
    f.add_argument("--truths", type=_truths, default=None, metavar="A,B",
                   help="truths of the cases (default all: arc, cosserat_hole_fit_0, "
                   "cosserat_hole_fit_1, rods)")  # fmt: skip
    f.add_argument("--frictions-gf", type=_frictions, default=None, metavar="F,G",
                   help="bench backbone friction, Coulomb gram-force (default 0.3,10)")  # fmt: skip
    f.add_argument("--bootstrap", type=positive_int, default=None, metavar="B",
                   help="bootstrap resamples (default 1000; 200 quick)")  # fmt: skip
    f.add_argument("--jobs", type=positive_int, default=1, metavar="N",
                   help="processes the truths run in (default 1)")  # fmt: skip
    f.add_argument("--twist-pieces", type=twist_pieces, default=1, metavar="N",
                   help="the twist estimator's elements per segment, 1-8 (default 1; "
                   "more run the reference kernel: milliseconds an estimate, minutes a "
                   "fit)")  # fmt: skip
    f.add_argument("--no-first-order", action="store_true",
                   help="skip the first-order part (ideal/corrected vs the first-order "
                   "Cosserat truth)")  # fmt: skip
    f.add_argument("--quick", action="store_true", help="a small grid and a short bench plan")
    add_args(f, "json", "quiet")
    f.set_defaults(handler=run_fidelity)


def _truths(text: str) -> tuple[str, ...]:
    from continuum_wrench.experiments.fidelity import TRUTHS

    names = tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [t for t in names if t not in TRUTHS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"unknown truth(s) {', '.join(bad) or '(none)'}; choose from {', '.join(TRUTHS)}"
        )
    return names


def _frictions(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not vals or any(not (0.0 <= v <= 100.0) for v in vals):
        raise argparse.ArgumentTypeError(f"frictions must be in [0, 100] gf: {text!r}")
    return vals


def run_fidelity(args: argparse.Namespace) -> int:
    from continuum_wrench.constants import GRAM_FORCE_N
    from continuum_wrench.experiments.fidelity import (
        MODELS,
        PAPER,
        CaseOptions,
        FidelityOptions,
        write_study,
    )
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
    ckw: dict[str, Any] = {
        "max_load_g": args.max_load_g,
        "probe_length_m": args.probe_length_m,
        "seed": args.seed,
        "bench": not args.no_bench,
        "jobs": args.jobs,
        "twist_pieces": args.twist_pieces,
    }
    for key, value in (
        ("truths", args.truths),
        ("frictions_gf", args.frictions_gf),
        ("bootstrap", args.bootstrap),
        ("n_configs", args.configs),
        ("loads_per_config", args.loads_per_config),
    ):
        if value is not None:
            ckw[key] = value
    cases = CaseOptions.for_quick(**ckw) if args.quick else CaseOptions(**ckw)
    out = out_dir(args.out)
    with Progress("study", unit="configurations", quiet=args.quiet) as bar:
        summary = write_study(opts, out, bar, cases, first_order=not args.no_first_order)
    if args.json:
        print_json(summary)
        return 0
    print("bench (held-out C3 after calibrating on C1, C2; through the simulated board):")
    for r in summary["bench"]:
        print(
            f"  {r['truth']:<20} {r['estimator']:<6} {r['friction_gf']:>5g} gf   force std "
            f"{r['force_std_g']:7.3f} g   moment std {r['moment_std_mNm']:7.3f} mN m"
        )
    print("grid (tared; the truth's own forces):")
    for r in summary["grid"]:
        print(
            f"  {r['truth']:<20} {r['estimator']:<6} n {r['n']:4d}   force p95 "
            f"{r['force_p95_g']:8.3f} g   moment p95 {r['moment_p95_mNm']:8.3f} mN m"
        )
    first = summary["first_order"]
    if first is None:
        print(f"wrote {out / 'report.md'} (and CSV, JSON, PNGs in {out})")
        return 0
    g = first["grid"]
    print("first-order part (ideal / corrected against the first-order Cosserat truth):")
    print(f"grid: {g['n_configs']} configurations, {g['n_loads']} loads (tared errors)")
    for k in MODELS:
        f, m = g[k]["tared_force_g"], g[k]["tared_moment_mnm"]
        print(
            f"  {k:<10} force {f['mean']:+7.2f} +- {f['std']:6.2f} g (median |e| "
            f"{f['median_abs']:.2f})   moment {m['mean']:+7.2f} +- {m['std']:6.2f} mN m "
            f"(median |e| {m['median_abs']:.2f})   within eq. 22: "
            f"{100 * g[k]['within_eq22_tared']:.0f} %"
        )
    b = first["bench"]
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
