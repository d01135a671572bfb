"""Helpers shared by the CLI modules: number lists, the robot model, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.errors import InputError


def float_list(text: str) -> list[float]:
    """argparse type: '60,-45,30' -> [60.0, -45.0, 30.0]; a clear message otherwise."""
    items = [t for t in text.replace(" ", ",").split(",") if t]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list of numbers")
    out = []
    for item in items:
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{item!r} is not a finite number")
        out.append(value)
    return out


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return value


def cpu_arg(text: str) -> str | int | None:
    """argparse type for ``--cpu``: auto, none or a CPU number (``_cpu.parse_cpu``)."""
    from continuum_wrench._cpu import parse_cpu
    from continuum_wrench.errors import BadValueError

    try:
        return parse_cpu(text)
    except BadValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a non-negative number")
    return value


def grid(text: str) -> tuple[float, float, int]:
    """argparse type: 'lo,hi,n' -> (lo, hi, n)."""
    values = float_list(text)
    if len(values) != 3 or values[2] < 2 or values[2] != int(values[2]):
        raise argparse.ArgumentTypeError(f"expected LO,HI,N with N >= 2 points, got {text!r}")
    return values[0], values[1], int(values[2])


def add_model_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="robot TOML file (default: the paper's Table II robot)",
    )
    parser.add_argument(
        "--corrected", action="store_true", help="use the kappa/theta_c corrections (eqs. 25-26)"
    )


def load_model(args: argparse.Namespace) -> Any:
    from dataclasses import replace

    from continuum_wrench.estimation import RobotModel

    model = RobotModel.from_toml(args.config) if args.config else RobotModel.reference()
    return replace(model, corrected=True) if args.corrected else model


def psi_rad(model: Any, psi_deg: list[float]) -> np.ndarray:
    if len(psi_deg) != 2 * model.n_segments:
        raise InputError(
            f"--psi-deg needs {2 * model.n_segments} values (theta_tL, delta_t per segment) "
            f"for this {model.n_segments}-segment robot, got {len(psi_deg)}"
        )
    return np.radians(np.asarray(psi_deg, float))


def print_json(obj: dict[str, Any]) -> None:
    json.dump(obj, sys.stdout, indent=2, default=_jsonable)
    sys.stdout.write("\n")


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def out_dir(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output directory {path}: {exc}") from exc
    return path


def add_cpu_arg(parser: argparse.ArgumentParser) -> None:
    """``--cpu auto|none|N``: the loop thread's CPU (``RunOptions.loop_cpu``)."""
    parser.add_argument(
        "--cpu",
        type=cpu_arg,
        default="auto",
        metavar="auto|none|N",
        help="pin the loop's thread to a CPU of its own, helpers (simulated board, view) "
        "to the others; auto (default): the highest-numbered CPU when there are two or more",
    )


def add_stale_after_arg(parser: argparse.ArgumentParser) -> None:
    """``--stale-after-s S``: the supervisor's stale-sample rule (``supervisor_from``)."""
    parser.add_argument(
        "--stale-after-s",
        type=positive_float,
        metavar="S",
        help="hold motion after a sample gap this long (default 0.05 s, the device "
        "heartbeat timeout; a busy small machine may stall longer)",
    )


def supervisor_from(args: argparse.Namespace) -> Any:
    """The service supervisor ``--stale-after-s`` asks for, or None for the default one."""
    from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig

    if getattr(args, "stale_after_s", None) is None:
        return None
    return Supervisor(SupervisorConfig(stale_after_s=args.stale_after_s))
