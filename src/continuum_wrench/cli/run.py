"""``continuum-wrench run``: the acquisition service (loop, recording, live view, stats)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from continuum_wrench.cli._common import add_args, add_foxglove_arg, add_view_args

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run the acquisition service: estimate the tip wrench live, record, view",
        description="Read the load cells at the device's rate, estimate the tip wrench "
        "(Xu & Simaan 2010, eqs. 16/17 with the eq. (22) bound), supervise, and publish to "
        "an MCAP recording and/or a Rerun view. Stops at --duration or on SIGINT/SIGTERM "
        "(motion disabled first, recording finished, exit status 0).",
    )
    add_args(p, "backend", "config", "calibration", "force", "record", "estimator")
    add_view_args(p, "serve a live Rerun view on 127.0.0.1:9876")
    add_foxglove_arg(p)
    add_args(
        p,
        "duration",
        "scenario",
        "stats_json",
        scenario="simulation scenario TOML (weights, contacts); 'demo' = the packaged one",
    )
    first = "move to this configuration first (theta_tL,delta_t per segment, degrees)"
    add_args(p, "psi_deg", psi_deg={"required": False, "help": first})
    add_args(
        p,
        "move_duration",
        "enable_motion",
        "cpu",
        "stale_after_s",
        enable_motion="allow --psi-deg to move a real rig (always allowed in simulation)",
    )
    p.add_argument(
        "--tare",
        action="store_true",
        help="tare in the commanded pose: after the --psi-deg move (or at the start), "
        "disable motion and zero the wrench there (recorded on /loadcell/tare)",
    )
    p.add_argument(
        "--record-can",
        action="store_true",
        help="also record every CAN frame, both directions, on /can/rx and /can/tx "
        "(can_msgs/msg/Frame; needs --record and a CAN link: can://, sim://); "
        "export them with export-can",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from continuum_wrench.cli._common import run_options, session_fields
    from continuum_wrench.daq.runner import run_service

    options = run_options(
        args,
        **session_fields(args),
        stats_json_path=args.stats_json,
        record_can=args.record_can,
        tare=args.tare,
    )
    summary = asyncio.run(run_service(options))
    brief = {
        k: summary[k]
        for k in ("samples", "gaps", "faults", "latency_us", "cpu_fraction", "sink_drops")
    }
    print(json.dumps(brief, default=str))
    from continuum_wrench.cli import EXIT_FAILED

    failure = summary.get("failure")
    if failure:  # a run that failed is not a success (issue 14); the stats say the same
        print(f"continuum-wrench run: error: {failure}", file=sys.stderr)
        return EXIT_FAILED
    return 0
