"""Replay speed: the column path against the record path, bare and with ``--out``.

Prints one JSON object. Makes a ``--seconds`` recording at 1 kHz: a real simulated run on
the virtual clock with a move (``run --backend sim://?clock=virtual --psi-deg ...
--scenario demo``, every per-sample topic, the live estimates), or with ``--synthetic``
the same topics written through ``McapRecorder`` with estimates from the live
``Estimator`` (a move: the positions change every 8 samples for 2 s). Then replays it
``--speed max`` (``replay()`` in this process), without and with ``--out``:

- ``columns``: the default path (``Recording.columns``, ``Estimator.estimate_block``,
  ``McapRecorder.write_encoded``);
- ``records``: the record path kept in the same code (``ReplayOptions.by_record``);
- ``baseline``: the replay of commit ``--baseline-commit`` (before the column path),
  loaded from git history into a temporary directory and run in a child process on the
  same file; skipped without git. Its ``bit_exact`` may be below ``samples``: that commit's
  wrench product (BLAS) rounds differently from today's kernel in the last bit.

Per path: ``x_real_time`` (log span / elapsed wall time, the best of ``--repeats``) and
``x_real_time_cpu`` (log span / the process's CPU time: on a shared machine the wall
time mostly measures the other processes). ``bit_exact == samples`` is asserted for the
column and the record path.

    .venv/bin/python benchmarks/bench_replay.py [--seconds 60] [--repeats 3] [--synthetic]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASELINE_COMMIT = "dc4e1f4"  # the last commit with the record-by-record replay only


def _record_sim(path: Path, seconds: float) -> None:
    from continuum_wrench.cli import main

    argv = ["run", "--backend", "sim://?clock=virtual", "--scenario", "demo"]
    argv += ["--psi-deg", "30,0,20,90,10,180", "--move-duration", "2"]
    argv += ["--duration", str(seconds), "--record", str(path)]
    with open(os.devnull, "w") as null:
        old = sys.stdout
        sys.stdout = null
        try:
            code = main(argv)
        finally:
            sys.stdout = old
    if code != 0:
        raise SystemExit(f"the simulated run failed (exit {code})")


def _record_synthetic(path: Path, seconds: float) -> None:
    """The per-sample topics of a run, with the live estimator's estimates."""
    from continuum_wrench.daq.pipeline import Estimator, estimate_records
    from continuum_wrench.daq.rig import load_calibration, load_robot
    from continuum_wrench.daq.service import configuration_names
    from continuum_wrench.logging import (
        BackboneState,
        CycleTiming,
        LoadCellRaw,
        McapRecorder,
        RecordingInfo,
        SimTruthWrench,
    )

    model, robot_text = load_robot(None)
    cal, cal_text = load_calibration(None, model.n_segments)
    model = cal.apply_kinematics(model)
    est = Estimator(model)
    names = [f"s{s}b{b}" for s in range(1, 4) for b in range(1, 4)]
    cfg = configuration_names(model.n_segments)
    rng = np.random.default_rng(0)
    start = np.array([math.pi / 2, 0.0] * 3)
    goal = np.array([math.pi / 2 - 0.5, 0.0, math.pi / 2 - 0.35, 1.57, math.pi / 2 - 0.17, 3.1])
    n = int(seconds * 1000)
    info = RecordingInfo(robot_config_toml=robot_text, calibration_toml=cal_text)
    with McapRecorder(path, info) as rec:
        q = model.joint_values(start)
        for i in range(n):
            st = 1_700_000_000 * 10**9 + i * 10**6
            if 1000 <= i < 3000 and i % 8 == 0:  # a 2 s move, positions every 8 samples
                s = (i - 1000) / 2000
                q = model.joint_values(start + (goal - start) * (3 * s * s - 2 * s**3))
            counts = np.clip(2448 + rng.normal(0, 3, 9), 0, 4095).astype(np.int64)
            forces = cal.load_cells.to_n(counts)
            e = est(q, forces)
            rec.publish(LoadCellRaw.topic, st, LoadCellRaw(i, counts, np.zeros(9, np.uint8)))
            rec.publish(BackboneState.topic, st, BackboneState(names, q, forces))
            for r in estimate_records(e, cfg):
                rec.publish(r.topic, st, r)
            rec.publish(SimTruthWrench.topic, st, SimTruthWrench(e.force_n, e.torque_nm))
            rec.publish(CycleTiming.topic, st, CycleTiming(st, st + 40_000, i))


def _baseline_tree(commit: str) -> Path | None:
    """The package at ``commit`` in a temporary directory (``git archive``), or None."""
    d = Path(tempfile.mkdtemp(prefix="bench_replay_baseline_"))
    try:
        tar = subprocess.run(
            ["git", "archive", commit, "src"], cwd=ROOT, check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(d)], input=tar, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return d / "src"


_CHILD = """
import json, sys, time
from pathlib import Path
from continuum_wrench.daq.replay import ReplayOptions, replay
src, out = Path(sys.argv[1]), (Path(sys.argv[2]) if sys.argv[2] != "-" else None)
c0 = time.process_time()
s = replay(ReplayOptions(src, out_path=out, progress=False))
s["cpu_s"] = time.process_time() - c0
print(json.dumps({k: s[k] for k in ("samples", "bit_exact", "elapsed_s", "log_span_s", "cpu_s")}))
"""


def _baseline(tree: Path, path: Path, out: Path | None) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path), str(out) if out else "-"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def _here(path: Path, out: Path | None, by_record: bool) -> dict[str, Any]:
    from continuum_wrench.daq.replay import ReplayOptions, replay

    c0 = time.process_time()
    s = replay(ReplayOptions(path, out_path=out, progress=False, by_record=by_record))
    s["cpu_s"] = time.process_time() - c0
    return s


def _figures(runs: list[dict[str, Any]]) -> dict[str, Any]:
    span = runs[0]["log_span_s"]
    wall = min(r["elapsed_s"] for r in runs)
    cpu = min(r["cpu_s"] for r in runs)
    return {
        "x_real_time": round(span / wall, 1),
        "x_real_time_cpu": round(span / cpu, 1),
        "elapsed_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "samples": runs[0]["samples"],
        "bit_exact": runs[0]["bit_exact"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--synthetic", action="store_true", help="McapRecorder, not a sim run")
    p.add_argument("--recording", type=Path, help="replay this file instead of making one")
    p.add_argument("--baseline-commit", default=BASELINE_COMMIT)
    p.add_argument("--no-baseline", action="store_true")
    args = p.parse_args(argv)
    tree = None if args.no_baseline else _baseline_tree(args.baseline_commit)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        path = args.recording or tmp / "run.mcap"
        t = time.perf_counter()
        if args.recording is None:
            (_record_synthetic if args.synthetic else _record_sim)(path, args.seconds)
        record_s = time.perf_counter() - t
        results: dict[str, dict[str, list[dict[str, Any]]]] = {}
        for _ in range(args.repeats):  # interleaved: the load changes over a run
            for out in (False, True):
                o = tmp / "re.mcap" if out else None
                key = "out" if out else "bare"
                for name in ("columns", "records", "baseline"):
                    if name == "baseline":
                        if tree is None:
                            continue
                        s = _baseline(tree, path, o)
                    else:
                        s = _here(path, o, by_record=name == "records")
                    results.setdefault(key, {}).setdefault(name, []).append(s)
        with open(path, "rb"):
            size = path.stat().st_size
    out: dict[str, Any] = {
        "recording": str(args.recording)
        if args.recording
        else "synthetic"
        if args.synthetic
        else "sim (virtual clock, a 2 s move)",
        "recording_s": args.seconds,
        "file_bytes": size,
        "record_s": round(record_s, 1),
        "load_average": list(os.getloadavg()),
        "baseline": args.baseline_commit if tree is not None else "skipped",
    }
    for key, per in results.items():
        out[key] = {name: _figures(runs) for name, runs in per.items()}
        for name in ("columns", "records"):
            f = out[key][name]
            assert f["bit_exact"] == f["samples"] > 0, (key, name, f)
        cols = out[key]["columns"]
        for name in ("records", "baseline"):
            if name in out[key]:
                ref = out[key][name]
                cols[f"speedup_cpu_vs_{name}"] = round(ref["cpu_s"] / cols["cpu_s"], 1)
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
