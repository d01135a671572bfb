"""``continuum-wrench master``: the reference master device for the teleop link.

Plays a scripted tip trajectory (``--script FILE``, TOML; see docs/teleop.md) or takes
keyboard input (``--keyboard``: a/d s/w f/r move -+x -+y -+z, space toggles the deadman,
c the clutch, q quits), sends authenticated commands to the robot's teleop service and
prints the force it receives and the robot's teleop state (DISABLED, ARMED, ENGAGED, HOLD,
FAULT). A script starts once the robot reports ARMED (``--wait-armed-s``; the deadman is
released meanwhile). ``--json`` prints the summary (commands sent, feedback received and
its rate, drops, the states seen) at the end. Exit status 0 for a session that engaged (or
never pressed the deadman) without a fault; 3, with one line on stderr saying why, when no
feedback came, the robot reported a fault, never reported ARMED or never engaged.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import doc_command, non_negative_float, positive_float

__all__ = ["register"]

HELP = "reference teleop master: play a script or use the keyboard, print the force"
EPILOG = (
    "example: continuum-wrench master --connect 127.0.0.1:47010 --key teleop.key "
    "--script circle.toml"
)


def register(sub: Any) -> None:
    p = doc_command(sub, "master", HELP, __doc__, EPILOG)
    p.add_argument("--connect", required=True, metavar="HOST:PORT", help="the teleop service")
    p.add_argument("--key", required=True, type=Path, metavar="FILE", help="pre-shared key")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--script", type=Path, metavar="FILE", help="scripted trajectory (TOML)")
    src.add_argument("--keyboard", action="store_true", help="keyboard master (TWIST mode)")
    p.add_argument(
        "--speed",
        type=positive_float,
        default=5.0,
        metavar="MM_S",
        help="keyboard master speed, mm/s (default 5)",
    )
    p.add_argument(
        "--wait-armed-s",
        type=non_negative_float,
        default=30.0,
        metavar="S",
        help="--script: start it once the robot reports ARMED, waiting at most S seconds "
        "(default 30; 0: start at once)",
    )
    p.add_argument("--quiet", action="store_true", help="do not print the force lines")
    p.add_argument("--json", action="store_true", help="print the summary as JSON at the end")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from continuum_wrench.cli import EXIT_FAILED
    from continuum_wrench.teleop.client import MasterClient
    from continuum_wrench.teleop.config import parse_address
    from continuum_wrench.teleop.master import master_failure, play_keyboard, play_script
    from continuum_wrench.teleop.protocol import load_key
    from continuum_wrench.teleop.script import MasterScript

    key = load_key(args.key)
    address = parse_address(args.connect, "--connect")
    out = None if args.quiet else sys.stdout
    with MasterClient(address, key) as client:
        if args.script is not None:
            script = MasterScript.from_toml(args.script)
            summary = play_script(client, script, out=out, ready_timeout_s=args.wait_armed_s)
        else:
            summary = play_keyboard(client, speed_m_s=args.speed * 1e-3, out=out or sys.stdout)
    summary.pop("feedback_log", None)
    if args.json:
        print(json.dumps(summary))
    failure = master_failure(summary, args.connect)
    if failure is not None:
        print(f"continuum-wrench master: error: {failure}", file=sys.stderr)
        return EXIT_FAILED
    return 0
