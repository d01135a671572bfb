"""``continuum-wrench sim serve --serial``: run the simulated bench board standalone.

Prints the pseudo-terminal path (open it like a real port:
``continuum-wrench probe --backend serial://<path>``) and serves until interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from continuum_wrench.cli._common import non_negative_int, number_type, seconds

__all__ = ["register"]

#: argparse types of ``sim serve``: the board's segment count and its line rate
segments = number_type(1, 16, integer=True, what="segments of the simulated board")
baud = number_type(300, 100_000_000, integer=True, what="bits per second")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("sim", help="simulated hardware", description=__doc__)
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    s = sub.add_parser("serve", help="serve the simulated board behind a pseudo-terminal")
    s.add_argument("--serial", action="store_true", required=True, help="serve over a pty")
    s.add_argument("--baud", type=baud, default=1_000_000, help="paced output rate (8N1)")
    s.add_argument("--segments", type=segments, default=3)
    s.add_argument("--scenario", metavar="TOML", help="scenario file ([device], [faults], plant)")
    s.add_argument("--seed", type=non_negative_int, default=None)
    s.add_argument(
        "--plant", metavar="MODULE:FACTORY", help="plant factory (default: the robot plant)"
    )
    s.add_argument(
        "--clock",
        choices=("real", "virtual", "paced"),
        default="real",
        help="real: the board keeps its own 1 kHz; virtual/paced: it runs tick by tick as "
        "the host grants them (open the port with ?clock=virtual or ?clock=paced)",
    )
    s.add_argument("--seconds", type=seconds, default=None, help="stop after this long")
    s.set_defaults(handler=serve)
    p.set_defaults(handler=lambda a: (p.print_help(), 2)[1])


def serve(args: argparse.Namespace) -> int:
    from continuum_wrench.cli.probe import load_factory
    from continuum_wrench.sim_backend.devices.backends import build_model, load_scenario
    from continuum_wrench.sim_backend.devices.serial_device import SerialDeviceEmulator

    scenario = (
        load_scenario(args.scenario, args.segments, plant=args.plant is None)
        if args.scenario
        else None
    )
    factory = load_factory(args.plant) if args.plant else None
    model = build_model(args.segments, plant_factory=factory, scenario=scenario, seed=args.seed)
    emu = SerialDeviceEmulator(model, baud=args.baud, clock=args.clock)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    emu.start()
    print(emu.path, flush=True)
    query = f"?baud={args.baud}" + ("" if args.clock == "real" else f"&clock={args.clock}")
    ticks = (
        f"{1 / model.config.sample_period_s:g} Hz"
        if args.clock == "real"
        else f"{model.config.sample_period_s * 1e3:g} ms ticks as the host grants them"
    )
    print(
        f"simulated board: {args.segments} segments, {ticks}, paced at {args.baud} baud; "
        f"open serial://{emu.path}{query}",
        file=sys.stderr,
        flush=True,
    )
    try:
        stop.wait(args.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    if emu.error is not None:
        print(f"simulator stopped on error: {emu.error}", file=sys.stderr)
        return 2
    return 0
