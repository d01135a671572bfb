"""``continuum-wrench calibrate``: fit kinematic corrections and load-cell gains to bench data."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import add_args, twist_pieces

__all__ = ["register"]

#: prior-std keys of --prior-std and their group (theta_c given in degrees)
_PRIOR_KEYS = {
    "kappa": "kappa",
    "theta_c_deg": "theta_c",
    "gain": "gain",
    "offset": "offset",
    "ei": "ei",
    "gj": "gj",
    "compliance": "compliance",
}


def _names(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return items


def _priors(text: str) -> dict[str, float]:
    """``kappa=0.2,theta_c_deg=10,gain=0.01,offset=20`` (``none``: no prior) -> SI."""
    out: dict[str, float] = {}
    for item in _names(text):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in _PRIOR_KEYS:
            raise argparse.ArgumentTypeError(
                f"{item!r}: expected KEY=STD with KEY one of {', '.join(_PRIOR_KEYS)}"
            )
        v = value.strip().lower()
        try:
            std = math.inf if v in ("none", "inf") else float(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r}: {value!r} is not a number") from None
        if not (std > 0 and (math.isfinite(std) or std == math.inf)):
            raise argparse.ArgumentTypeError(f"{item!r}: a prior std must be > 0 (or none)")
        out[_PRIOR_KEYS[key]] = math.radians(std) if key == "theta_c_deg" else std
    return out


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return v


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit kappa_t, theta_tc (eqs. 25-26) and load-cell gain/offset to bench data",
        description="Regularised nonlinear least squares on a bench run's data (its output "
        "directory or bench.mcap): the kinematic corrections per segment and the per-channel "
        "load-cell gain and offset, or a chosen subset, each with a prior about its nominal "
        "value. Reports parameter uncertainties and correlations, how many parameter "
        "directions the data identify, and the error statistics before and after, on the "
        "fitted and on held-out configurations; warns when a parameter ends on a bound or "
        "the held-out error rises (--strict: exit 3, no file). Writes a calibration file "
        "that run, replay and bench accept (--calibration), with the robot and board it "
        "was fitted for.",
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
    p.add_argument(
        "--prior-std",
        type=_priors,
        default=None,
        metavar="KEY=STD,...",
        help="prior std about the nominal values, per group: kappa, theta_c_deg, gain "
        "(relative), offset (counts); with --estimator twist also ei, gj, compliance (of "
        "the log stiffness); 'none' for no prior (default kappa=0.2, theta_c_deg=10, "
        "gain=0.01, offset=20, ei=0.2, gj=1, compliance=0.5)",
    )
    p.add_argument(
        "--data-std",
        type=_positive,
        default=None,
        metavar="G",
        help="error floor of the bench data in g and mN m that weighs the prior (default 0.1)",
    )
    p.add_argument(
        "--cv",
        action="store_true",
        help="also cross-validate: leave each fitted configuration out in turn, refit, and "
        "report its error before and after (a rise is a warning)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="a parameter on a bound or a held-out error that rose is an error (exit 3, "
        "nothing written)",
    )
    add_args(
        p,
        "estimator",
        estimator={
            "help": "the estimator to calibrate: paper (default) or twist (also fits its "
            "stiffness: the groups ei, gj, compliance are added to --fit, and the file gets "
            "a [twist] table)"
        },
    )
    p.add_argument(
        "--twist-pieces",
        type=twist_pieces,
        default=None,
        metavar="N",
        help="with --estimator twist: constant-strain elements per segment, 1-8 (default: "
        "the bench data's [twist] table's, else 1); the file's [twist] records it and the "
        "estimator built from the file takes it; more than 1 runs the reference kernel "
        "(milliseconds an estimate: for bench, replay and study, not the 1 kHz loop)",
    )
    add_args(p, "json", "quiet")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.cli import EXIT_FAILED
    from continuum_wrench.cli._common import print_json
    from continuum_wrench.estimation.calibration import DEFAULT_DATA_STD
    from continuum_wrench.experiments.calibration_io import (
        fitted_calibration,
        load_bench_data,
        run_calibration,
    )
    from continuum_wrench.progress import Progress

    groups: list[str] = []
    for g in args.fit:
        groups += ["kappa", "theta_c"] if g == "kinematics" else [g]
    with Progress("calibrate", unit="fits", quiet=args.quiet) as bar:
        bar.note(f"reading {args.source}")
        data = load_bench_data(args.source)
        data_std = DEFAULT_DATA_STD if args.data_std is None else args.data_std
        fit, summary = run_calibration(
            data,
            groups,
            args.holdout,
            args.shape,
            args.prior_std,
            data_std,
            cv=args.cv,
            progress=bar,
            estimator=args.estimator,
            twist_pieces=args.twist_pieces,
        )
    failed = bool(args.strict and summary["warnings"])
    if not failed:
        note = (
            f"Calibration fitted by `continuum-wrench calibrate` (Xu & Simaan 2010, eqs. 25-26)"
            f"\nfrom {summary['source']}; fitted on {', '.join(summary['fitted_configs'])}"
            f"; held out: {', '.join(summary['held_out_configs']) or 'none'}"
        )
        fitted_calibration(data.calibration, fit, summary).save(args.out, note)
        summary["out"] = str(args.out)
    else:
        summary["out"] = None
    for line in summary["warnings"]:
        print(
            f"continuum-wrench calibrate: {'error' if failed else 'warning'}: {line}",
            file=sys.stderr,
        )
    for line in summary["notes"]:
        print(f"continuum-wrench calibrate: note: {line}", file=sys.stderr)
    if args.json:
        print_json(summary)
        return EXIT_FAILED if failed else 0
    print(f"fit {', '.join(summary['fit'])} ({summary['message']})")
    print(
        f"  {summary['rank']} of {summary['n_parameters']} directions identified by the data; "
        f"condition {summary['condition'] or float('inf'):.3g}"
    )
    for name, v in summary["parameters"].items():
        if name.startswith(("kappa", "theta_c", "ei_", "gj_", "compliance_")):
            unit = {"theta_c": " deg", "ei_": " N m^2", "gj_": " N m^2", "compliance": " m/N"}
            tail = next((u for k, u in unit.items() if name.startswith(k)), "")
            print(f"  {name} = {v['value']:.5g} +- {v['std']:.2g}{tail}")
    names, corr = summary["correlation"]["names"], summary["correlation"]["matrix"]
    pairs = sorted(
        ((corr[i][j], names[i], names[j]) for i in range(len(names)) for j in range(i)),
        key=lambda t: -abs(t[0]),
    )
    strong = [f"{a}/{b} {r:+.2f}" for r, b, a in pairs if abs(r) >= 0.9]
    if strong:
        more = f" and {len(strong) - 5} more" if len(strong) > 5 else ""
        print(f"  strong correlations (|r| >= 0.9): {', '.join(strong[:5])}{more}")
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
    for c, r in ((summary["cross_validation"] or {}).get("left_out") or {}).items():
        b, a = r["before"], r["after"]
        print(
            f"  cv: {c} left out: force std {b['force_std_g']:.3f} -> {a['force_std_g']:.3f} g,"
            f" moment std {b['moment_std_mNm']:.3f} -> {a['moment_std_mNm']:.3f} mN m"
        )
    if failed:
        print("fit check failed (--strict): nothing written")
        return EXIT_FAILED
    print(f"wrote {args.out}")
    return 0
