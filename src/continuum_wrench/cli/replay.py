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


def _jobs(text: str) -> int:
    from continuum_wrench.cli._common import number_type

    return int(number_type(1, 64, integer=True, what="worker processes")(text))


def register(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="re-estimate the wrench from a recording's raw load-cell counts and positions",
        description="Re-run the live estimator on /loadcell/raw and /backbone/state of a "
        "recording, with its recorded calibration and robot (bit-for-bit the recorded "
        "/wrench/estimate) or with new ones. Drives no hardware.",
    )
    p.add_argument(
        "input",
        type=Path,
        nargs="+",
        metavar="IN.mcap",
        help="one recording, or several (re-estimated in parallel: --jobs, --dask)",
    )
    add_args(
        p,
        "calibration",
        "force",
        "config",
        calibration="a new calibration TOML",
        force="apply a calibration fitted for another robot or board than the recording's",
        config="a new robot TOML",
    )
    p.add_argument(
        "--out",
        type=Path,
        metavar="RE.mcap|DIR",
        help="write the replayed topics (with several logs: a directory, DIR/NAME.replay.mcap)",
    )
    jobs = p.add_mutually_exclusive_group()
    jobs.add_argument(
        "--jobs",
        type=_jobs,
        default=1,
        metavar="N",
        help="replay several logs in N processes of this machine (default 1)",
    )
    jobs.add_argument(
        "--dask",
        metavar="tcp://HOST:8786",
        help="replay the logs on a Dask distributed cluster (the [cluster] extra); its "
        "workers must see the same paths",
    )
    add_view_args(p, "serve a live Rerun view")
    p.add_argument(
        "--speed", type=_speed, default=None, metavar="1|max", help="1 = real time; default max"
    )
    add_args(
        p,
        "estimator",
        estimator={
            "default": None,
            "help": "wrench estimator: paper or twist (default: the recording's, else paper)",
        },
    )
    add_args(p, "json", "quiet")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import print_json
    from continuum_wrench.daq.replay import ReplayOptions, replay

    options = ReplayOptions(
        input_path=args.input[0],
        calibration_path=args.calibration,
        force_calibration=args.force,
        config_path=args.config,
        out_path=args.out,
        view=args.view,
        save_view_path=args.save_view,
        speed=args.speed,
        progress=not args.quiet,
        estimator=args.estimator,
    )
    if len(args.input) > 1 or args.dask is not None:
        return _run_many(args, options)
    summary = replay(options)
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


def _run_many(args: argparse.Namespace, options: Any) -> int:
    """Several logs: one table across them; exit 1 (one line) if any log failed."""
    import sys
    from dataclasses import replace

    from continuum_wrench.cli._common import print_json
    from continuum_wrench.daq.replay_jobs import replay_many
    from continuum_wrench.progress import Progress

    with Progress("replay", len(args.input), unit="logs", quiet=args.quiet) as progress:
        result = replay_many(
            args.input,
            replace(options, out_path=None),
            jobs=args.jobs,
            dask_address=args.dask,
            out_dir=args.out,
            on_done=lambda done, _n: progress.update(done),
        )
    if args.json:
        print_json(result)
    else:
        _print_table(result)
    if result["failed"]:
        bad = [r for r in result["logs"] if r["error"]]
        print(
            f"continuum-wrench replay: error: {len(bad)} of {len(result['logs'])} logs failed; "
            f"first: {bad[0]['input']}: {bad[0]['error']}",
            file=sys.stderr,
        )
        return 1
    return 0


def _print_table(result: dict[str, Any]) -> None:
    rows = result["logs"]
    width = max(len("log"), *(len(r["input"]) for r in rows))
    print(f"{'log':<{width}}  {'samples':>8}  {'bit-exact':>9}  {'elapsed s':>9}  truth / error")
    for r in rows:
        if r["error"]:
            print(f"{r['input']:<{width}}  {'-':>8}  {'-':>9}  {'-':>9}  {r['error']}")
            continue
        truth = r.get("truth")
        tail = (
            f"force error p95 {truth['force_err_g']['p95']:.3f} g, "
            f"moment p95 {truth['moment_err_mNm']['p95']:.3f} mN m"
            if truth
            else "no truth recorded"
        )
        print(
            f"{r['input']:<{width}}  {r['samples']:>8}  "
            f"{r['bit_exact']:>4}/{r['compared']:<4}  {r['elapsed_s']:>9.2f}  {tail}"
        )
    print(
        f"{len(rows)} logs, {result['samples']} samples in {result['elapsed_s']:.2f} s "
        f"({result['samples_per_s']:.0f} samples/s, {result['engine']}, "
        f"{result['workers']} workers)"
    )
