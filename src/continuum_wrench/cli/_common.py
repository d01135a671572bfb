"""Helpers shared by the CLI modules: number lists, the robot model, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.constants import TWIST_MAX_PIECES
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


#: the longest time any command's seconds argument takes (about 115 days): beyond it a
#: duration is a typo, and ns arithmetic on it would overflow
MAX_SECONDS = 1e7


def number_type(
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    integer: bool = False,
    what: str = "",
) -> Callable[[str], float]:
    """An argparse type for one number: finite, in [lo, hi] (``(lo, hi]`` with ``lo_open``),
    a whole number with ``integer``. Every numeric option of the command line goes through
    it, so NaN, inf, negative or huge durations, rates and speeds are refused alike:
    argparse names the option (``argument --seconds: '-1' must be ...``), exit status 2.
    """
    if integer:
        kind = "a whole number"
    else:
        kind = "a number"
    if lo == -math.inf and hi == math.inf:
        rule = f"must be a finite {kind.removeprefix('a ')}"
    elif lo_open and lo == 0 and hi == math.inf:
        rule = f"must be a positive {kind.removeprefix('a ')}"
    elif lo == 0 and hi == math.inf:
        rule = f"must be a non-negative {kind.removeprefix('a ')}"
    elif hi == math.inf:
        rule = f"must be {kind} {'>' if lo_open else '>='} {lo:g}"
    elif lo == -math.inf:
        rule = f"must be {kind} <= {hi:g}"
    else:
        rule = f"must be {kind} in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    if what:
        rule += f" ({what})"

    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {kind}") from None
        if not integer and not math.isfinite(value):  # ints are exact (and may be huge)
            raise argparse.ArgumentTypeError(f"{text!r} is not finite: it {rule}")
        below = value <= lo if lo_open else value < lo
        if below or value > hi:
            raise argparse.ArgumentTypeError(f"{text!r} {rule}")
        return value

    parse.__name__ = "integer" if integer else "number"
    return parse


#: argparse type: a finite number > 0
positive_float = number_type(0.0, lo_open=True)
#: argparse type: a finite number >= 0
non_negative_float = number_type(0.0)
#: argparse type: any finite number
finite_float = number_type()
#: argparse type: a duration in seconds, 0 < S <= MAX_SECONDS
seconds = number_type(0.0, MAX_SECONDS, lo_open=True, what="seconds")
#: argparse type: a whole number >= 1
positive_int: Callable[[str], int] = number_type(1, integer=True)  # type: ignore[assignment]
#: argparse type: a whole number >= 0 (seeds)
non_negative_int: Callable[[str], int] = number_type(0, integer=True)  # type: ignore[assignment]
#: argparse type: the twist estimator's elements per segment, 1..TWIST_MAX_PIECES
twist_pieces: Callable[[str], int] = number_type(  # type: ignore[assignment]
    1, TWIST_MAX_PIECES, integer=True, what="elements per segment"
)


def cpu_arg(text: str) -> str | int | None:
    """argparse type for ``--cpu``: auto, none or a CPU number (``host.cpu.parse_cpu``)."""
    from continuum_wrench.errors import BadValueError
    from continuum_wrench.host.cpu import parse_cpu

    try:
        return parse_cpu(text)
    except BadValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


#: the most points of one grid axis (``index map``/``design``)
MAX_GRID = 2001


def grid(text: str) -> tuple[float, float, int]:
    """argparse type: 'lo,hi,n' -> (lo, hi, n)."""
    values = float_list(text)
    if len(values) != 3 or not 2 <= values[2] <= MAX_GRID or values[2] != int(values[2]):
        raise argparse.ArgumentTypeError(
            f"expected LO,HI,N with 2 <= N <= {MAX_GRID} points, got {text!r}"
        )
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
    from continuum_wrench.experiments.report import jsonable

    json.dump(obj, sys.stdout, indent=2, default=jsonable)
    sys.stdout.write("\n")


def out_dir(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output directory {path}: {exc}") from exc
    return path


#: the options several commands share, by name: (flag, ``add_argument`` keywords). A
#: command adds them with :func:`add_args`, changing a keyword where its text differs.
SHARED_ARGS: dict[str, tuple[str, dict[str, Any]]] = {
    "psi_deg": (
        "--psi-deg",
        {
            "type": float_list,
            "required": True,
            "metavar": "LIST",
            "help": "theta_1L,delta_1,... in degrees (theta_tL = 90 is straight)",
        },
    ),
    "backend": ("--backend", {"default": "sim://", "metavar": "URL", "help": "default: sim://"}),
    "config": (
        "--config",
        {"type": Path, "metavar": "FILE", "help": "robot TOML (default: Table II)"},
    ),
    "calibration": ("--calibration", {"type": Path, "metavar": "FILE", "help": "calibration TOML"}),
    "force": (
        "--force",
        {
            "action": "store_true",
            "help": "apply a calibration fitted for another robot or board (warns instead of "
            "refusing)",
        },
    ),
    "record": ("--record", {"type": Path, "metavar": "OUT.mcap", "help": "record an MCAP file"}),
    "duration": ("--duration", {"type": seconds, "metavar": "S", "help": "stop after S seconds"}),
    "scenario": (
        "--scenario",
        {"metavar": "FILE|demo", "help": "simulation scenario (sim:// only)"},
    ),
    "stats_json": (
        "--stats-json",
        {"type": Path, "metavar": "FILE", "help": "write the run summary"},
    ),
    "move_duration": (
        "--move-duration",
        {"type": seconds, "metavar": "S", "help": "duration of that move"},
    ),
    "enable_motion": (
        "--enable-motion",
        {"action": "store_true", "help": "allow moving a real rig"},
    ),
    "json": ("--json", {"action": "store_true", "help": "print the summary as JSON"}),
    #: the per-sample estimator (``daq.pipeline.make_estimator``)
    "estimator": (
        "--estimator",
        {
            "choices": ("paper", "twist"),
            "default": "paper",
            "help": "wrench estimator: paper (Xu & Simaan eqs. 16/17, the default) or twist "
            "(the deflected shape with twist; stiffness from the calibration's [twist])",
        },
    ),
    #: no progress on stderr (``continuum_wrench.progress``); errors still are printed
    "quiet": (
        "--quiet",
        {
            "action": "store_true",
            "help": "no progress on stderr (by default a bar on a terminal, else a line every "
            "few seconds with the ETA); errors and warnings are still printed",
        },
    ),
    #: the loop thread's CPU (``RunOptions.loop_cpu``)
    "cpu": (
        "--cpu",
        {
            "type": cpu_arg,
            "default": "auto",
            "metavar": "auto|none|N",
            "help": "pin the loop's thread to a CPU of its own, helpers (simulated board, view) "
            "to the others; auto (default): the highest-numbered CPU when there are two or more",
        },
    ),
    #: the supervisor's stale-sample rule (``supervisor_from``)
    "stale_after_s": (
        "--stale-after-s",
        {
            "type": seconds,
            "metavar": "S",
            "help": "hold motion after a sample gap this long, or when the loop reads a sample "
            "this old (default 0.05 s, the device heartbeat timeout; a busy small machine may "
            "stall longer)",
        },
    ),
}


def add_args(parser: argparse.ArgumentParser, *names: str, **changes: dict[str, Any] | str) -> None:
    """Add the :data:`SHARED_ARGS` ``names`` in order; ``name=TEXT`` changes one's help,
    ``name={...}`` any of its keywords."""
    unknown = set(changes) - set(names)
    if unknown:
        raise KeyError(f"changes for options not added: {sorted(unknown)}")
    for name in names:
        flag, kw = SHARED_ARGS[name]
        change = changes.get(name, {})
        parser.add_argument(
            flag, **{**kw, **({"help": change} if isinstance(change, str) else change)}
        )


def doc_command(sub: Any, name: str, help: str, doc: str | None, epilog: str) -> Any:
    """A sub-command whose description is its module's docstring (kept as written) with an
    example as the epilog (``move``, ``reset``, ``teleop``, ``master``)."""
    return sub.add_parser(
        name,
        help=help,
        description=doc,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def add_view_args(parser: argparse.ArgumentParser, view_help: str) -> None:
    """``--view`` or ``--save-view VIEW.rrd`` (one of them): the Rerun view."""
    view = parser.add_mutually_exclusive_group()
    view.add_argument("--view", action="store_true", help=view_help)
    view.add_argument("--save-view", type=Path, metavar="VIEW.rrd", help="write a Rerun file")


def run_options(args: argparse.Namespace, **fields: Any) -> Any:
    """The service's ``RunOptions`` from the options ``run``, ``move`` and ``teleop`` share
    (backend, robot files, recording, scenario, CPU, supervisor); ``fields`` the rest."""
    from continuum_wrench.daq.runner import RunOptions

    shared = {
        "backend_url": args.backend,
        "config_path": args.config,
        "calibration_path": args.calibration,
        "force_calibration": getattr(args, "force", False),
        "record_path": args.record,
        "scenario": args.scenario,
        "enable_motion": getattr(args, "enable_motion", False),
        "supervisor": supervisor_from(args),
        "loop_cpu": args.cpu,
        "estimator": getattr(args, "estimator", "paper"),
    }
    return RunOptions(**{**shared, **fields})


def session_fields(args: argparse.Namespace) -> dict[str, Any]:
    """What ``run`` and ``teleop`` also pass: the view, the duration, the first move."""
    return {
        "view": args.view,
        "save_view_path": args.save_view,
        "duration_s": args.duration,
        "psi_deg": args.psi_deg,
        "move_duration_s": args.move_duration,
        "foxglove": getattr(args, "foxglove", None),
    }


def _foxglove_address(text: str) -> tuple[str, int]:
    from continuum_wrench.errors import InputError
    from continuum_wrench.logging.foxglove_sink import parse_address

    try:
        return parse_address(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_foxglove_arg(p: argparse.ArgumentParser) -> None:
    """``--foxglove [HOST:]PORT``: a live Foxglove WebSocket view (run, teleop)."""
    p.add_argument(
        "--foxglove",
        nargs="?",
        const="127.0.0.1:8765",
        type=_foxglove_address,
        metavar="[HOST:]PORT",
        help="serve the topics live to Foxglove over its WebSocket protocol (foxglove-sdk); "
        "default 127.0.0.1:8765, loopback unless a host is given",
    )


def add_experiment_args(
    parser: argparse.ArgumentParser, force: bool = False, **changes: dict[str, Any] | str
) -> None:
    """``bench run`` and ``palpate``'s rig options, in their order: --backend, --out, --config,
    --calibration, [--force], --scenario (``changes`` as :func:`add_args`)."""
    add_args(parser, "backend", backend="default sim://")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR")
    names = ("config", "calibration", *(("force",) if force else ()), "scenario", "estimator")
    add_args(parser, *names, config="robot TOML (default Table II)", **changes)


def experiment_options(args: argparse.Namespace) -> dict[str, Any]:
    """What ``bench run`` and ``palpate`` pass alike to their options (``ExperimentOptions``)."""
    return {
        "backend_url": args.backend,
        "out_dir": out_dir(args.out),
        "config_path": args.config,
        "calibration_path": args.calibration,
        "scenario": args.scenario,
        "enable_motion": args.enable_motion,
        "progress": not args.quiet,
        "estimator": args.estimator,
    }


def supervisor_from(args: argparse.Namespace) -> Any:
    """The service supervisor ``--stale-after-s`` asks for, or None for the default one."""
    from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig

    if getattr(args, "stale_after_s", None) is None:
        return None
    return Supervisor(SupervisorConfig(stale_after_s=args.stale_after_s))
