"""``continuum-wrench reset``: report a board's latched fault; ``--clear`` clears it.

Opens the backend (motion stays disabled), prints the board's state and the fault it has
latched, if any, on one line (``--json``: an object with ``state``, ``fault`` and
``cleared``). Nothing clears a fault by itself: ``--clear`` sends the fault reset
(``Backend.reset_fault``) and confirms, from a heartbeat sent after it, that the board left
FAULT. Exit status: 0 when no fault is latched or it was cleared; 3 when a fault is latched
and was not cleared (no ``--clear``, or the board kept it: the line says why); 2 when the
backend cannot be opened.
"""

from __future__ import annotations

import argparse
import asyncio
import json
from typing import Any

from continuum_wrench.cli._common import doc_command

__all__ = ["register"]

HELP = "report a board's latched fault; --clear clears it"
EPILOG = "example: continuum-wrench reset --backend serial:///dev/ttyACM0 --clear"


def register(subparsers: Any) -> None:
    p = doc_command(subparsers, "reset", HELP, __doc__, EPILOG)
    p.add_argument("--backend", required=True, metavar="URL", help="backend URL")
    p.add_argument("--clear", action="store_true", help="send the fault reset and confirm it")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run)


async def reset_board(url: str, clear: bool) -> tuple[dict[str, Any], str | None]:
    """Open ``url``, read its state and latched fault, clear it if ``clear``.

    Returns the report (``state``: the board's state at the end; ``fault``: the fault found
    latched, or None; ``cleared``: whether it was cleared) and, when a latched fault was not
    cleared, why (else None).
    """
    from continuum_wrench.actuation.backend import BackendConfig
    from continuum_wrench.actuation.lifecycle import LifecycleState
    from continuum_wrench.actuation.registry import open_backend, url_segments
    from continuum_wrench.errors import DeviceFaultError, HeartbeatTimeoutError

    backend = open_backend(url, config=BackendConfig(n_segments=url_segments(url)))
    async with backend:
        dev = backend.device
        latched = backend.state is LifecycleState.FAULT
        fault = dev.fault.name if latched else None
        cleared = False
        why: str | None = None
        if latched and not clear:
            why = (
                f"{url}: the board has fault {fault} latched; clear it with "
                f"`continuum-wrench reset --backend {url} --clear`"
            )
        elif latched:
            try:
                await backend.reset_fault()
            except (DeviceFaultError, HeartbeatTimeoutError) as exc:
                why = f"{url}: fault {fault} not cleared: {exc}"
            else:
                cleared = backend.state is not LifecycleState.FAULT
                if not cleared:  # a fault reported again right after the reset
                    why = f"{url}: the board latched {backend.device.fault.name} again"
        state = backend.device.state
        report = {
            "state": state.name if state is not None else None,
            "fault": fault,
            "cleared": cleared,
        }
    return report, why


def _line(url: str, r: dict[str, Any]) -> str:
    if r["fault"] is None:
        return f"{url}: board {r['state']}, no fault latched"
    if r["cleared"]:
        return f"{url}: fault {r['fault']} cleared; board {r['state']} (motion disabled)"
    return f"{url}: board {r['state']}, fault {r['fault']} latched"


def run(args: argparse.Namespace) -> int:
    import sys

    from continuum_wrench.cli import EXIT_FAILED

    report, why = asyncio.run(reset_board(args.backend, args.clear))
    print(json.dumps(report) if args.json else _line(args.backend, report))
    if why is not None:
        print(f"continuum-wrench reset: error: {why}", file=sys.stderr)
        return EXIT_FAILED
    return 0
