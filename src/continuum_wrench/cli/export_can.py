"""``continuum-wrench export-can``: a recording's raw CAN frames as a Vector ASC or BLF log."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser(
        "export-can",
        help="write the /can/rx and /can/tx frames of a recording to OUT.asc or OUT.blf",
    )
    p.add_argument("input", type=Path, metavar="IN.mcap", help="a recording with CAN frames")
    p.add_argument(
        "output",
        type=Path,
        metavar="OUT.asc|OUT.blf",
        help="the CAN log to write; the suffix picks the format (python-can's writers)",
    )
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.actuation.can_record import export_can
    from continuum_wrench.cli._common import print_json

    report = export_can(args.input, args.output)
    if args.json:
        print_json(report.as_dict())
        return 0
    span = (report.last_stamp_ns - report.first_stamp_ns) / 1e9
    print(
        f"{report.in_path} -> {report.out_path}: {report.rx_frames} rx + "
        f"{report.tx_frames} tx frames over {span:.3f} s"
    )
    return 0
