"""Many logs replayed at once: the speed-up of ``replay A B ... --jobs 2`` over ``--jobs 1``.

Records ``--logs`` recordings of ``--seconds`` each on the simulated rig (virtual clock),
then replays all of them with 1 worker (the baseline, in the same run) and with 2 (and with
``--dask``: on a Dask ``LocalCluster`` of 2 worker processes). Every replay must be
bit-exact. Target (issue 18): at least 1.6x from 1 to 2 jobs on this 2-core machine; it
needs the machine's second core free, so the figure depends on what else runs.
Prints one JSON object.

    .venv/bin/python benchmarks/bench_replay_jobs.py [--logs 4] [--seconds 10] [--dask]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from continuum_wrench.cli import main as cli
from continuum_wrench.daq.replay import ReplayOptions
from continuum_wrench.daq.replay_jobs import replay_many


def _record(d: Path, n: int, seconds: float) -> list[Path]:
    paths = []
    for k in range(n):
        p = d / f"log{k}.mcap"
        argv = ["run", "--backend", "sim://?clock=virtual", "--duration", str(seconds)]
        if cli([*argv, "--scenario", "demo", "--record", str(p)]) != 0:
            raise SystemExit(f"recording {p} failed")
        paths.append(p)
    return paths


def _figures(res: dict) -> dict:
    assert res["failed"] == 0, res
    assert res["bit_exact"] == res["compared"] == res["samples"], res
    return {
        "engine": res["engine"],
        "workers": res["workers"],
        "elapsed_s": round(res["elapsed_s"], 3),
        "samples_per_s": round(res["samples_per_s"], 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        devnull = open(os.devnull, "w")  # the recordings print their summaries
        saved, sys.stdout = sys.stdout, devnull
        try:
            logs = _record(Path(tmp), a.logs, a.seconds)
        finally:
            sys.stdout = saved
            devnull.close()
        opts = ReplayOptions(input_path=logs[0], progress=False)
        one = _figures(replay_many(logs, opts, jobs=1))
        two = _figures(replay_many(logs, opts, jobs=2))
        out = {
            "logs": a.logs,
            "log_seconds": a.seconds,
            "cpus": os.cpu_count(),
            "baseline_jobs_1": one,
            "jobs_2": two,
            "speedup_1_to_2": round(one["elapsed_s"] / two["elapsed_s"], 3),
            "target_speedup": 1.6,
        }
        if a.dask:
            from distributed import LocalCluster

            with LocalCluster(
                n_workers=2, threads_per_worker=1, dashboard_address=None, host="127.0.0.1"
            ) as cluster:
                out["dask_local_2"] = _figures(
                    replay_many(logs, opts, dask_address=cluster.scheduler_address)
                )
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
