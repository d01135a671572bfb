"""``continuum-wrench teleop``: the acquisition service driven by a master over the network.

Runs the service (as ``continuum-wrench run``: recording, view, supervision, stats) with
the master link on ``--listen`` (UDP, 127.0.0.1:47010 by default; HMAC-SHA256 with the
pre-shared ``--key`` file, which must be mode 600) and the task-space teleop controller.
Motion needs the local enable (``--enable``, or ``enable`` typed on the console) AND the
master's deadman press. Console commands (one per line on stdin, when it is a terminal or
with ``--console``): enable, disable, reset, tare, accept (a second master session),
status. ``--psi-deg`` moves to a start configuration first (once the loop runs; the local
enable follows the move). The force fed back is tared at each engage. Limits, scaling and
filters come from ``--teleop-config`` (TOML, docs/teleop.md). Exit status 0 for a session
that ended cleanly, 3 for one that ended in a fault or whose start failed (one line on
stderr names it), 2 for a bad argument or file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import add_args, add_foxglove_arg, add_view_args, doc_command

__all__ = ["register"]

HELP = "run the service under a teleop master (UDP, HMAC), with force feedback"
EPILOG = (
    "example: continuum-wrench teleop --backend sim:// --key teleop.key --enable "
    "--psi-deg 70,-45,60,0,50,150 --record teleop.mcap"
)


def register(sub: Any) -> None:
    p = doc_command(sub, "teleop", HELP, __doc__, EPILOG)
    add_args(p, "backend")
    p.add_argument("--key", required=True, type=Path, metavar="FILE", help="pre-shared key")
    p.add_argument(
        "--listen",
        metavar="HOST:PORT",
        help="UDP address of the master link (default 127.0.0.1:47010 or the config's)",
    )
    p.add_argument("--enable", action="store_true", help="give the local enable at start")
    p.add_argument("--console", action="store_true", help="read operator commands on stdin")
    p.add_argument("--teleop-config", type=Path, metavar="FILE", help="teleop TOML")
    add_args(p, "config", "calibration", "record", "estimator")
    add_view_args(p, "serve a live Rerun view")
    add_foxglove_arg(p)
    add_args(p, "duration", "scenario", "stats_json")
    first = {"required": False, "help": "move to this configuration first"}
    add_args(p, "psi_deg", psi_deg=first)
    add_args(p, "move_duration", "cpu", "stale_after_s", move_duration="that move's time")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import json

    from continuum_wrench.cli._common import run_options, session_fields
    from continuum_wrench.daq.runner import write_stats
    from continuum_wrench.teleop.config import TeleopConfig
    from continuum_wrench.teleop.protocol import load_key
    from continuum_wrench.teleop.runner import TeleopOptions, run_teleop

    load_key(args.key)  # a bad key file fails before the rig is opened
    config = TeleopConfig.from_toml(args.teleop_config) if args.teleop_config else TeleopConfig()
    options = TeleopOptions(
        run=run_options(args, **session_fields(args), enable_motion=args.enable),
        key_path=args.key,
        config=config,
        listen=args.listen,
        enable=args.enable,
        console=True if args.console else None,
    )
    summary = asyncio.run(run_teleop(options))
    if args.stats_json is not None:
        write_stats(args.stats_json, summary)
    brief = {k: summary[k] for k in ("samples", "gaps", "faults", "latency_us", "move_error")}
    brief["teleop"] = summary.get("teleop")
    print(json.dumps(brief, default=str))
    failure = summary.get("failure")
    if failure:  # a session that ended in a fault is not a success
        from continuum_wrench.cli import EXIT_FAILED

        print(f"continuum-wrench teleop: error: {failure}", file=sys.stderr)
        return EXIT_FAILED
    return 0
