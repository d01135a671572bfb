"""``continuum-wrench run``: the acquisition service (loop, recording, live view, stats)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import (
    add_cpu_arg,
    add_stale_after_arg,
    float_list,
    seconds,
    supervisor_from,
)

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
    p.add_argument("--backend", default="sim://", metavar="URL", help="default: sim://")
    p.add_argument("--config", type=Path, metavar="FILE", help="robot TOML (default: Table II)")
    p.add_argument("--calibration", type=Path, metavar="FILE", help="calibration TOML")
    p.add_argument(
        "--force",
        action="store_true",
        help="apply a calibration fitted for another robot or board (warns instead of refusing)",
    )
    p.add_argument("--record", type=Path, metavar="OUT.mcap", help="record an MCAP file")
    view = p.add_mutually_exclusive_group()
    view.add_argument(
        "--view", action="store_true", help="serve a live Rerun view on 127.0.0.1:9876"
    )
    view.add_argument("--save-view", type=Path, metavar="VIEW.rrd", help="write a Rerun file")
    p.add_argument("--duration", type=seconds, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--scenario",
        metavar="FILE|demo",
        help="simulation scenario TOML (weights, contacts); 'demo' = the packaged one",
    )
    p.add_argument("--stats-json", type=Path, metavar="FILE", help="write the run summary")
    p.add_argument(
        "--psi-deg",
        type=float_list,
        metavar="LIST",
        help="move to this configuration first (theta_tL,delta_t per segment, degrees)",
    )
    p.add_argument("--move-duration", type=seconds, metavar="S", help="duration of that move")
    p.add_argument(
        "--enable-motion",
        action="store_true",
        help="allow --psi-deg to move a real rig (always allowed in simulation)",
    )
    add_cpu_arg(p)
    add_stale_after_arg(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from continuum_wrench.daq.runner import RunOptions, run_service

    supervisor = supervisor_from(args)

    options = RunOptions(
        backend_url=args.backend,
        config_path=args.config,
        calibration_path=args.calibration,
        force_calibration=args.force,
        record_path=args.record,
        view=args.view,
        save_view_path=args.save_view,
        duration_s=args.duration,
        scenario=args.scenario,
        stats_json_path=args.stats_json,
        psi_deg=args.psi_deg,
        move_duration_s=args.move_duration,
        enable_motion=args.enable_motion,
        supervisor=supervisor,
        loop_cpu=args.cpu,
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
