"""``continuum-wrench recover``: rebuild an indexed MCAP from a killed recording."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser(
        "recover",
        help="restore every complete chunk of a killed/truncated recording into a valid MCAP",
    )
    p.add_argument("input", type=Path, metavar="IN.mcap", help="the damaged recording")
    p.add_argument("output", type=Path, metavar="OUT.mcap", help="the rebuilt recording")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from continuum_wrench.cli._common import print_json
    from continuum_wrench.logging import recover

    report = recover(args.input, args.output)
    if args.json:
        print_json(report.as_dict())
        return 0
    state = "complete" if report.was_complete else f"truncated at byte {report.truncated_at_byte}"
    print(f"{report.in_path} ({report.input_bytes} bytes, {state}) -> {report.out_path}")
    if report.first_log_time_ns is not None and report.last_log_time_ns is not None:
        span = (report.last_log_time_ns - report.first_log_time_ns) / 1e9
        print(f"saved {report.total_messages} messages spanning {span:.3f} s")
    else:
        print("saved 0 messages")
    for topic, n in report.messages.items():
        print(f"  {topic:28s} {n}")
    if report.skipped_chunks:
        print(f"skipped {report.skipped_chunks} corrupted chunk(s)")
    if report.attachments or report.metadata:
        print(f"kept metadata {report.metadata} and attachments {report.attachments}")
    return 0
