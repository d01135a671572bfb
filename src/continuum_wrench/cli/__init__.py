"""The ``continuum-wrench`` command line.

Each sub-command lives in its own module of this package and exposes
``register(subparsers)``; the module's heavy imports happen inside its handler so that
``continuum-wrench --help`` stays fast. Every ``ContinuumWrenchError`` becomes a one-line
message on stderr and exit status 2; nothing prints a traceback for bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from continuum_wrench import __version__
from continuum_wrench.errors import (
    ChildSinkError,
    ContinuumWrenchError,
    DeviceFaultError,
    DisconnectedError,
    HeartbeatTimeoutError,
    MotionAbortedError,
    RecordingStoppedError,
)

__all__ = [
    "COMMAND_MODULES",
    "EXIT_ERROR",
    "EXIT_FAILED",
    "EXIT_OK",
    "RUN_FAILURES",
    "build_parser",
    "main",
]

#: Sub-command modules, in the order ``--help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "continuum_wrench.cli.index",
    "continuum_wrench.cli.estimate",
    "continuum_wrench.cli.probe",
    "continuum_wrench.cli.sim",
    "continuum_wrench.cli.recover",
    "continuum_wrench.cli.export_can",
    "continuum_wrench.cli.reset",
    "continuum_wrench.cli.run",
    "continuum_wrench.cli.replay",
    "continuum_wrench.cli.bench",
    "continuum_wrench.cli.study",
    "continuum_wrench.cli.calibrate",
    "continuum_wrench.cli.palpate",
    "continuum_wrench.cli.move",
    "continuum_wrench.cli.teleop",
    "continuum_wrench.cli.master",
)

EXIT_OK = 0
#: a bad argument or file, or an operation refused before it started
EXIT_ERROR = 2
#: the operation ran and failed: a move aborted, the link lost, the board faulted, the
#: recording failed (one line on stderr says which; ``failure`` in the run's stats)
EXIT_FAILED = 3
#: errors that end an operation which had started (a bench, a palpation, a probe): EXIT_FAILED
RUN_FAILURES: tuple[type[ContinuumWrenchError], ...] = (
    DeviceFaultError,
    DisconnectedError,
    HeartbeatTimeoutError,
    MotionAbortedError,
    RecordingStoppedError,
    ChildSinkError,
)


class _Parser(argparse.ArgumentParser):
    """argparse with exit status 2 and a one-line message naming the argument (no usage
    block: ``--help`` shows that), as every other refusal of the command line."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_ERROR, f"{self.prog}: error: {' '.join(message.split())}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="continuum-wrench",
        description="Intrinsic wrench sensing for multi-segment continuum robots "
        "(Xu & Simaan, IEEE T-RO 2010).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


#: Options whose value is a number list that may start with a minus sign.
_LIST_OPTIONS = (
    "--psi-deg",
    "--tau-n",
    "--prior",
    "--ratios",
    "--x-range-deg",
    "--y-range-deg",
    "--theta-range-deg",
    "--start-psi-deg",
)


def _join_negative_lists(argv: list[str]) -> list[str]:
    """Turn ``--psi-deg -45,30`` into ``--psi-deg=-45,30`` (argparse would read an option)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if (
            arg in _LIST_OPTIONS
            and nxt is not None
            and nxt.startswith("-")
            and len(nxt) > 1
            and (nxt[1].isdigit() or nxt[1] == ".")
        ):
            out.append(f"{arg}={nxt}")
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    parser = build_parser()
    raw = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(_join_negative_lists(raw))
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return EXIT_ERROR
    try:
        return int(handler(args) or EXIT_OK)
    except ContinuumWrenchError as exc:
        print(f"continuum-wrench {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED if isinstance(exc, RUN_FAILURES) else EXIT_ERROR
    except KeyboardInterrupt:
        return 130
