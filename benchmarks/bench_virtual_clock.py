"""The simulated rig on the virtual clock: samples per second of wall time, host CPU per sample.

Three measurements in one run, each on ``sim://?clock=virtual`` (the board in its own
process, in lockstep with the host):

- ``bare_read``, the baseline: a loop that only reads samples (``Backend.read_sample``):
  what the link and the lockstep grants cost, with no estimator and no recording;
- ``pipeline``: an experiment session as ``bench run`` has it (acquisition service,
  estimator, MCAP recording, the session's sample collector), reading through a planned
  move and then averaging windows;
- ``bench_run`` (with ``--bench``): the whole default ``bench run`` plan, wall time.

Host CPU is the loop thread's own CPU time (``time.thread_time``) per sample; the board's is
in its own process and not counted. The wall rate depends on how busy the machine is (the
baseline, measured in the same run, shows that). Prints one JSON object.

    .venv/bin/python benchmarks/bench_virtual_clock.py [--samples 10000] [--bench]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.experiments.bench import BenchOptions, load_plan, run_bench
from continuum_wrench.experiments.session import Session, SessionOptions

URL = "sim://?clock=virtual"
#: a configuration of the default bench plan (C1), in degrees
PSI_DEG = (60.0, -45.0, 30.0, 0.0, 10.0, 150.0)


def _rates(n: int, wall_s: float, cpu_s: float) -> dict[str, float]:
    return {
        "samples": n,
        "wall_s": round(wall_s, 3),
        "samples_per_s": round(n / wall_s, 1),
        "host_cpu_us_per_sample": round(cpu_s / n * 1e6, 1),
    }


async def bare_read(n: int) -> dict[str, float]:
    async with open_backend(URL) as b:
        for _ in range(100):  # the board's start-up is not what is measured
            await b.read_sample()
        t0, c0 = time.perf_counter(), time.thread_time()
        for _ in range(n):
            await b.read_sample()
        return _rates(n, time.perf_counter() - t0, time.thread_time() - c0)


async def pipeline(n: int, tmp: Path) -> dict[str, float]:
    opts = SessionOptions(backend_url=URL, record_path=tmp / "pipeline.mcap")
    async with Session(opts) as s:
        await s.wait_samples(100)
        svc = s.service
        assert svc is not None
        first = svc.stats.samples
        t0, c0 = time.perf_counter(), time.thread_time()
        await s.move_to(np.radians(PSI_DEG), 3.0)
        while svc.stats.samples - first < n:
            await s.window(500)
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        done = svc.stats.samples - first
    return _rates(done, wall, cpu)


async def bench_run(tmp: Path) -> dict[str, float]:
    o = BenchOptions(plan=load_plan(None), out_dir=tmp / "bench", progress=False)
    t0, c0 = time.perf_counter(), time.thread_time()
    summary = await run_bench(o)
    wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    return {
        "wall_s": round(wall, 2),
        "host_cpu_s": round(cpu, 2),
        "force_rms_g": summary["stats"]["force"]["rms_g"],
        "moment_rms_mNm": summary["stats"]["moment"]["rms_mNm"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000)
    ap.add_argument("--bench", action="store_true", help="also time the default bench run")
    a = ap.parse_args(argv)
    out: dict[str, object] = {"url": URL, "load_average_1min": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        out["bare_read"] = base = asyncio.run(bare_read(a.samples))
        out["pipeline"] = pipe = asyncio.run(pipeline(a.samples, tmp))
        out["pipeline_vs_bare_wall"] = round(base["samples_per_s"] / pipe["samples_per_s"], 2)
        out["pipeline_extra_host_cpu_us_per_sample"] = round(
            pipe["host_cpu_us_per_sample"] - base["host_cpu_us_per_sample"], 1
        )
        if a.bench:
            out["bench_run"] = asyncio.run(bench_run(tmp))
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    json.dump(out, sys.stdout, indent=2, default=lambda x: None if math.isnan(x) else x)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
