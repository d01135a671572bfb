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
from pathlib import Path
from typing import Any

from continuum_wrench.cli._common import (
    add_cpu_arg,
    add_stale_after_arg,
    float_list,
    positive_float,
    seconds,
    supervisor_from,
)

__all__ = ["register"]

EPILOG = "example: continuum-wrench move --backend sim:// --psi-deg 70,-45,60,0,50,150 --speed 5"


def register(sub: Any) -> None:
    p = sub.add_parser(
        "move",
        help="move the robot to a configuration (smooth, within the limits) and exit",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--backend", default="sim://", metavar="URL", help="default: sim://")
    p.add_argument(
        "--psi-deg",
        type=float_list,
        required=True,
        metavar="LIST",
        help="goal configuration: theta_tL,delta_t per segment, degrees (90 = straight)",
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument("--duration", type=seconds, metavar="S", help="move duration, s")
    how.add_argument(
        "--speed",
        type=positive_float,
        metavar="MM_S",
        help="peak actuator speed, mm/s (at most 0.8 x the velocity limit)",
    )
    p.add_argument("--config", type=Path, metavar="FILE", help="robot TOML (default: Table II)")
    p.add_argument("--calibration", type=Path, metavar="FILE", help="calibration TOML")
    p.add_argument(
        "--force",
        action="store_true",
        help="apply a calibration fitted for another robot or board (warns instead of refusing)",
    )
    p.add_argument("--record", type=Path, metavar="OUT.mcap", help="record the move")
    p.add_argument("--scenario", metavar="FILE|demo", help="simulation scenario (sim:// only)")
    p.add_argument(
        "--enable-motion", action="store_true", help="required to move a real (non-sim) rig"
    )
    add_cpu_arg(p)
    add_stale_after_arg(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import json

    import numpy as np

    from continuum_wrench.actuation.lifecycle import LifecycleState
    from continuum_wrench.actuation.registry import is_simulated
    from continuum_wrench.cli import EXIT_ERROR, EXIT_FAILED
    from continuum_wrench.daq.runner import RunOptions, run_service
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

    supervisor = supervisor_from(args)
    options = RunOptions(
        backend_url=args.backend,
        config_path=args.config,
        calibration_path=args.calibration,
        force_calibration=args.force,
        record_path=args.record,
        scenario=args.scenario,
        enable_motion=args.enable_motion,
        supervisor=supervisor,
        on_start=on_start,
        loop_cpu=args.cpu,
        goal_psi_deg=args.psi_deg,
    )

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
