"""``continuum-wrench replay``: re-run the estimator on a recording's raw channels."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import add_args, add_view_args

__all__ = ["register"]


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    from continuum_wrench.cli._common import number_type

    return number_type(0.0, 1e6, lo_open=True, what="a factor of real time, or 'max'")(text)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="re-estimate the wrench from a recording's raw load-cell counts and positions",
        description="Re-run the live estimator on /loadcell/raw and /backbone/state of a "
        "recording, with its recorded calibration and robot (bit-for-bit the recorded "
        "/wrench/estimate) or with new ones. Drives no hardware.",
    )
    p.add_argument("input", type=Path, metavar="IN.mcap")
    add_args(
        p,
        "calibration",
        "force",
        "config",
        calibration="a new calibration TOML",
        force="apply a calibration fitted for another robot or board than the recording's",
        config="a new robot TOML",
    )
    p.add_argument("--out", type=Path, metavar="RE.mcap", help="write the replayed topics")
    add_view_args(p, "serve a live Rerun view")
    p.add_argument(
        "--speed", type=_speed, default=None, metavar="1|max", help="1 = real time; default max"
    )
    add_args(p, "json", "quiet")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import print_json
    from continuum_wrench.daq.replay import ReplayOptions, replay

    summary = replay(
        ReplayOptions(
            input_path=args.input,
            calibration_path=args.calibration,
            force_calibration=args.force,
            config_path=args.config,
            out_path=args.out,
            view=args.view,
            save_view_path=args.save_view,
            speed=args.speed,
            progress=not args.quiet,
        )
    )
    if args.json:
        print_json(summary)
        return 0
    print(
        f"replayed {summary['samples']} samples of {summary['input']} "
        f"({summary['log_span_s']:.2f} s of log in {summary['elapsed_s']:.2f} s, "
        f"{summary['x_real_time']:.1f}x real time)"
    )
    print(
        f"estimates bit-for-bit equal to the recorded ones: {summary['bit_exact']}/"
        f"{summary['compared']}"
        + (f" (max |diff| {summary['max_abs_diff']:.3g})" if summary["max_abs_diff"] else "")
    )
    if summary["out"]:
        print(f"wrote {summary['out']}")
    return 0
