"""``continuum-wrench move``: run the service, move to a configuration, exit.

The move is the service's ``move_to`` (quintic bend-vector trajectory, ``daq.motion``): the
goal must lie within the bend limits, every actuator stays inside its position window and
within the velocity and acceleration limits. ``--duration`` fixes the time (refused if it
is too short); ``--speed`` fixes the peak actuator speed instead. A real rig needs
``--enable-motion``. Prints one JSON line (goal, duration, samples, faults) and exits 0 when
the move completed, 2 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from continuum_wrench.cli._common import (
    add_args,
    doc_command,
    positive_float,
    run_options,
    seconds,
)

__all__ = ["register"]

HELP = "move the robot to a configuration (smooth, within the limits) and exit"
EPILOG = "example: continuum-wrench move --backend sim:// --psi-deg 70,-45,60,0,50,150 --speed 5"


def register(sub: Any) -> None:
    p = doc_command(sub, "move", HELP, __doc__, EPILOG)
    add_args(p, "backend")
    goal = "goal configuration: theta_tL,delta_t per segment, degrees (90 = straight)"
    add_args(p, "psi_deg", psi_deg=goal)
    how = p.add_mutually_exclusive_group()
    how.add_argument("--duration", type=seconds, metavar="S", help="move duration, s")
    how.add_argument(
        "--speed",
        type=positive_float,
        metavar="MM_S",
        help="peak actuator speed, mm/s (at most 0.8 x the velocity limit)",
    )
    add_args(
        p,
        *("config", "calibration", "force", "record", "scenario", "enable_motion"),
        *("cpu", "stale_after_s"),
        record="record the move",
        enable_motion="required to move a real (non-sim) rig",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import json

    import numpy as np

    from continuum_wrench.actuation.lifecycle import LifecycleState
    from continuum_wrench.actuation.registry import is_simulated
    from continuum_wrench.cli import EXIT_ERROR, EXIT_FAILED
    from continuum_wrench.daq.runner import run_service
    from continuum_wrench.daq.service import AcquisitionService
    from continuum_wrench.errors import CommandError, ConfigError, InputError, SafetyError

    if not (is_simulated(args.backend) or args.enable_motion):
        raise SafetyError(f"moving a real rig ({args.backend}) needs --enable-motion")
    result: dict[str, Any] = {"error": None, "done": False}
    speed = args.speed * 1e-3 if args.speed is not None else None

    async def mover(service: AcquisitionService, psi: np.ndarray) -> None:
        try:
            await service.move_to(psi, args.duration, speed)
            result["done"] = True
        except Exception as exc:  # reported in the JSON line and the exit status
            result["error"] = f"{type(exc).__name__}: {exc}"
            # a move the limits refuse is a bad argument (2); one that failed, 3
            result["refused"] = isinstance(exc, (CommandError, InputError, ConfigError))
        finally:
            service.stop()

    async def on_start(service: AcquisitionService) -> None:
        # length, bend limits and actuator windows were checked before anything opened
        # (RunOptions.goal_psi_deg); the model is the same
        psi = np.radians(np.asarray(args.psi_deg, dtype=float))
        if service.backend.state is not LifecycleState.ENABLED:
            await service.backend.enable()
        result["task"] = asyncio.get_running_loop().create_task(mover(service, psi))

    options = run_options(args, on_start=on_start, goal_psi_deg=args.psi_deg)

    async def main() -> dict[str, Any]:
        summary = await run_service(options)
        task = result.pop("task", None)
        if task is not None:
            await asyncio.gather(task, return_exceptions=True)
        return summary

    summary = asyncio.run(main())
    line = {
        "psi_deg": args.psi_deg,
        "done": result["done"],
        "error": result["error"],
        "samples": summary["samples"],
        "faults": summary["faults"],
        "hold_reasons": summary["hold_reasons"],
    }
    print(json.dumps(line))
    if result["done"] and not summary.get("failure"):
        return 0
    # the reason on stderr too, one line, as every refusal of the command line
    reason = result["error"] or summary.get("failure") or "the move did not complete"
    if summary["hold_reasons"]:
        reason += f" (held: {', '.join(map(str, summary['hold_reasons']))})"
    print(f"continuum-wrench move: error: {' '.join(reason.split())}", file=sys.stderr)
    return EXIT_ERROR if result.get("refused") else EXIT_FAILED
