"""``continuum-wrench probe``: the first thing to run on a new rig.

Connects WITHOUT enabling motion, reads samples for a while and reports the sample rate,
sequence gaps, framing/CRC errors, per-channel statistics in counts and newtons,
saturation, stuck channels and the device states.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
from typing import Any

from continuum_wrench.cli._common import seconds

__all__ = [
    "load_factory",
    "main",
    "probe",
    "register",
]

EPILOG = "example: continuum-wrench probe --backend sim+serial:// --seconds 2 --json"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "probe",
        help="read a rig's load cells without enabling motion and report link health",
        description=__doc__,
        epilog=EPILOG,
    )
    p.add_argument("--backend", required=True, metavar="URL", help="backend URL (sim://, ...)")
    p.add_argument("--seconds", type=seconds, default=2.0, help="how long to read (default 2)")
    p.add_argument("--calibration", metavar="TOML", help="load-cell / encoder calibration file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--plant",
        metavar="MODULE:FACTORY",
        help="sim:// and sim+serial:// only: plant factory (default: the robot plant)",
    )
    p.set_defaults(handler=main)


def load_factory(spec: str) -> Any:
    """``module:attribute`` -> the attribute (a plant factory)."""
    import importlib

    from continuum_wrench.errors import BackendUnavailableError

    mod, _, attr = spec.partition(":")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError, ValueError) as exc:
        raise BackendUnavailableError(f"cannot load plant factory {spec!r}: {exc}") from exc


async def probe(
    url: str, seconds: float, calibration: str | None = None, **backend_options: Any
) -> dict[str, Any]:
    """Read for ``seconds`` and return the report (the JSON object of ``--json``).

    ``backend_options`` go to :func:`open_backend` (e.g. ``plant_factory`` for sim URLs).
    """
    import numpy as np

    from continuum_wrench.actuation.backend import BackendConfig
    from continuum_wrench.actuation.messages import ChannelStatus
    from continuum_wrench.actuation.registry import open_backend, url_segments
    from continuum_wrench.actuation.units import Calibration
    from continuum_wrench.errors import BackendError

    n_segments = url_segments(url)
    cal = Calibration.from_toml(calibration, n_segments) if calibration else None
    backend = open_backend(
        url, config=BackendConfig(n_segments=n_segments, calibration=cal), **backend_options
    )
    counts: list[np.ndarray] = []
    forces: list[np.ndarray] = []
    flags: list[np.ndarray] = []
    stamps: list[int] = []
    errors: list[str] = []
    async with backend:
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while loop.time() < end:
            try:
                s = await backend.read_sample()
            except BackendError as exc:  # reported, not fatal: that is what a probe is for
                errors.append(f"{type(exc).__name__}: {exc}")
                if len(errors) > 100:
                    break
                continue
            counts.append(s.counts)
            forces.append(s.forces_n)
            flags.append(s.status)
            stamps.append(s.stamp_ns)
        stats = backend.stats
        dev = backend.device
        budget = backend.budget()
        state = backend.state.value
    n = len(counts)
    c = np.array(counts) if n else np.zeros((0, backend.n_channels))
    f = np.array(forces) if n else np.zeros((0, backend.n_channels))
    st = np.array(flags) if n else np.zeros((0, backend.n_channels), dtype=np.uint8)
    span = (stamps[-1] - stamps[0]) / 1e9 if n > 1 else 0.0
    rail = int(ChannelStatus.SATURATED_LOW | ChannelStatus.SATURATED_HIGH)  # either bit
    channels = []
    for k in range(backend.n_channels):
        col, fcol, scol = c[:, k], f[:, k], st[:, k]
        channels.append(
            {
                "channel": k,
                "segment": k // 3,
                "backbone": k % 3,
                "mean_counts": float(col.mean()) if n else math.nan,
                "std_counts": float(col.std()) if n else math.nan,
                "min_counts": int(col.min()) if n else None,
                "max_counts": int(col.max()) if n else None,
                "mean_n": float(fcol.mean()) if n else math.nan,
                "std_n": float(fcol.std()) if n else math.nan,
                "min_n": float(fcol.min()) if n else math.nan,
                "max_n": float(fcol.max()) if n else math.nan,
                "saturated_samples": int(np.count_nonzero(scol & rail)),
                "stuck": bool(n and scol[-1] & ChannelStatus.STUCK),
            }
        )
    return {
        "backend": url,
        "seconds": seconds,
        "samples": n,
        "rate_hz": (n - 1) / span if span > 0 else 0.0,
        "gaps": stats.gaps,
        "lost_samples": stats.lost_samples,
        "frame_errors": stats.frame_errors,
        "framing_errors": stats.framing_errors,
        "checksum_errors": stats.checksum_errors,
        "protocol_errors": stats.protocol_errors,
        "incomplete_groups": stats.incomplete,
        "heartbeat_timeouts": stats.heartbeat_timeouts,
        "late_heartbeats": stats.late_heartbeats,
        "device_faults": stats.device_faults,
        "errors": errors,
        "backend_state": state,
        "device_state": dev.state.name if dev.state is not None else None,
        "device_fault": dev.fault.name,
        "actuator_states": [s.name for s in dev.actuator_states],
        "actuator_faults": [s.name for s in dev.actuator_faults],
        "actuator_positions_m": list(dev.positions_m),
        "link_load": budget.load,
        "link_budget": budget.describe(),
        "channels": channels,
    }


def _text(r: dict[str, Any]) -> str:
    lines = [
        f"backend       {r['backend']}",
        f"samples       {r['samples']} in {r['seconds']:g} s  ({r['rate_hz']:.1f} Hz)",
        f"gaps          {r['gaps']} ({r['lost_samples']} samples lost)",
        f"frame errors  {r['frame_errors']} (framing {r['framing_errors']}, CRC "
        f"{r['checksum_errors']}, protocol {r['protocol_errors']})",
        f"heartbeats    {r['heartbeat_timeouts']} timeouts, {r['late_heartbeats']} late",
        f"device        {r['device_state']} (fault {r['device_fault']}); backend "
        f"{r['backend_state']}",
        f"actuators     {', '.join(r['actuator_states']) or 'no status yet'}",
        f"link          {r['link_budget']}",
        "",
        " ch seg bb   mean_cnt  std_cnt  min  max     mean_N    std_N  sat stuck",
    ]
    for ch in r["channels"]:
        lines.append(
            f"{ch['channel']:>3} {ch['segment']:>3} {ch['backbone']:>2} "
            f"{ch['mean_counts']:>10.2f} {ch['std_counts']:>8.2f} {ch['min_counts']!s:>4} "
            f"{ch['max_counts']!s:>4} {ch['mean_n']:>10.4f} {ch['std_n']:>8.4f} "
            f"{ch['saturated_samples']:>4} {'yes' if ch['stuck'] else 'no':>5}"
        )
    for e in r["errors"][:10]:
        lines.append(f"error: {e}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    options = {"plant_factory": load_factory(args.plant)} if args.plant else {}
    report = asyncio.run(probe(args.backend, args.seconds, args.calibration, **options))
    if args.json:
        print(json.dumps(report, allow_nan=True))
    else:
        print(_text(report))
    return 0
