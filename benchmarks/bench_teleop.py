"""Teleoperation at 1 kHz on ``sim://`` with recording on: latency and feedback rate.

The reference master runs in its own process (``continuum-wrench master --script``, a
circle at 500 Hz); the service runs ``run_teleop`` with the board at 1 kHz and an MCAP
recording. Measured:

- master-to-setpoint latency: a command datagram read by the loop (the receiver's stamp)
  -> the first setpoint computed from it returned by ``backend.write_setpoints`` (p50, p99,
  max); also to the first setpoint actually sent on the link (the link carries setpoints at
  ``setpoint_rate_hz``, 250 Hz, so up to 4 ms more);
- force-feedback rate: datagrams sent by the service and received by the master, per
  second of the engaged phase;
- the loop's sample-to-publish latency and CPU, against the baseline measured in the same
  run: the same service, recording on, without the teleop controller.

    .venv/bin/python benchmarks/bench_teleop.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.protocol import write_key
from continuum_wrench.teleop.runner import TeleopOptions, run_teleop

PSI_DEG = [70.0, -45.0, 60.0, 0.0, 50.0, 150.0]
IDLE_S = 3.5  # the service starts and moves to PSI_DEG meanwhile


def _pct(values: list[int]) -> dict[str, float]:
    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=float) / 1e3
    return {
        "n": int(a.size),
        "p50_us": float(np.percentile(a, 50)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
    }


def _brief(summary: dict[str, Any]) -> dict[str, Any]:
    return {
        "samples": summary["samples"],
        "rate_hz": summary["rate_hz"],
        "gaps": summary["gaps"],
        "faults": summary["faults"],
        "loop_latency_us": summary["latency_us"],
        "cpu_fraction": summary["cpu_fraction"],
        "sink_drops": summary["sink_drops"],
        "hold_reasons": summary["hold_reasons"],
    }


def _options(tmp: Path, name: str, seconds: float) -> RunOptions:
    return RunOptions(
        backend_url="sim://",
        scenario={"plant": {"corrected": False, "gravity": False}},
        duration_s=seconds,
        psi_deg=PSI_DEG,
        move_duration_s=1.0,
        record_path=tmp / f"{name}.mcap",
        supervisor=Supervisor(SupervisorConfig(stale_after_s=0.5)),
        signals=False,
        status=False,
    )


def _script(path: Path, seconds: float) -> None:
    path.write_text(
        "rate_hz = 500.0\n"
        f'[[phase]]\nkind = "idle"\nduration_s = {IDLE_S}\n'
        '[[phase]]\nkind = "hold"\nduration_s = 0.3\n'
        f'[[phase]]\nkind = "circle"\nradius_m = 0.006\nperiod_s = 3.0\nturns = {seconds / 3.0}\n'
        '[[phase]]\nkind = "hold"\nduration_s = 0.5\n'
    )


async def _teleop(tmp: Path, seconds: float) -> dict[str, Any]:
    key = tmp / "bench.key"
    write_key(key)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    script = tmp / "circle.toml"
    _script(script, seconds)
    lat_call: list[int] = []
    lat_sent: list[int] = []
    engaged: dict[str, int] = {}

    def on_ready(session: Any) -> None:
        backend = session.service.backend
        ctl = session.controller
        orig = backend.write_setpoints
        last = {"call": None, "sent": None}

        async def timed(positions: Any, **kw: Any) -> bool:
            sent = await orig(positions, **kw)
            done = time.monotonic_ns()
            recv = ctl.setpoint_command_recv_ns
            if recv is not None and ctl._coupled:
                if recv != last["call"]:
                    lat_call.append(done - recv)
                    last["call"] = recv
                if sent and recv != last["sent"]:
                    lat_sent.append(done - recv)
                    last["sent"] = recv
                engaged.setdefault("first_ns", done)
                engaged["last_ns"] = done
                engaged["fb_first"] = engaged.get("fb_first", ctl.feedback_sent)
                engaged["fb_last"] = ctl.feedback_sent
            return sent

        backend.write_setpoints = timed

    config = TeleopConfig.from_mapping({"link": {"listen": f"127.0.0.1:{port}"}})
    master = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "continuum_wrench",
            "master",
            "--connect",
            f"127.0.0.1:{port}",
            "--key",
            str(key),
            "--script",
            str(script),
            "--quiet",
            "--json",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    total = IDLE_S + 0.3 + seconds + 0.5 + 1.0
    opts = TeleopOptions(
        run=_options(tmp, "teleop", total),
        key_path=key,
        config=config,
        enable=True,
        on_ready=on_ready,
    )
    summary = await run_teleop(opts)
    out, _ = await asyncio.to_thread(master.communicate, timeout=60)
    m = json.loads(out.strip().splitlines()[-1])
    span = (engaged.get("last_ns", 0) - engaged.get("first_ns", 0)) / 1e9
    fb_rate = (engaged.get("fb_last", 0) - engaged.get("fb_first", 0)) / span if span > 0 else 0
    return {
        **_brief(summary),
        "master_to_setpoint_call": _pct(lat_call),
        "master_to_setpoint_sent": _pct(lat_sent),
        "feedback_sent_rate_hz": fb_rate,
        "feedback_received_by_master": m["feedback_received"],
        "master_commands_sent": m["commands_sent"],
        "master_feedback_rate_hz_whole_script": m["feedback_rate_hz"],
        "teleop": {k: v for k, v in summary["teleop"].items() if k in ("state", "counters")},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="engaged (circle) time")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        base = asyncio.run(run_service(_options(tmp, "base", IDLE_S + 0.8 + args.seconds)))
        tele = asyncio.run(_teleop(tmp, args.seconds))
    print(
        json.dumps(
            {
                "benchmark": "teleop",
                "sample_rate_hz": 1000,
                "recording": True,
                "baseline_service_without_teleop": _brief(base),
                "teleop": tele,
                "loop_latency_p99_ratio": tele["loop_latency_us"]["p99"]
                / max(base["latency_us"]["p99"], 1e-9),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
