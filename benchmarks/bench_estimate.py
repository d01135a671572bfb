"""Benchmark of the estimator (issue 18, target 7: one estimate <= 5x a bare 6x6 numpy
solve; a batch of 1e5 >= 0.15 of a batched 6x6 numpy solve, and >= 3e5 samples/s).

Prints one JSON object. Baselines are measured in the same run, interleaved with the
measured code, and the best of several rounds is kept for both, so that machine noise hits
both sides alike; ``single_ratio_median`` is the median over the rounds of each round's
ratio. Run: ``python benchmarks/bench_estimate.py [--rounds R] [--batch N]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
import timeit

import numpy as np

from continuum_wrench.estimation import RobotModel


def best_per_call(fn, number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=3)) / number


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--number", type=int, default=3000)
    args = ap.parse_args()

    model = RobotModel.reference()
    rng = np.random.default_rng(0)
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    tau = model.backbone_forces(psi, np.array([0.1, -0.2, 0.3, 0.004, -0.002, 0.001]))
    a6 = rng.random((6, 6)) + 2 * np.eye(6)
    b6 = rng.random(6)

    n = args.batch
    bp = np.empty((n, 6))
    bp[:, 0::2] = np.radians(90.0 - rng.uniform(5, 85, (n, 3)))
    bp[:, 1::2] = rng.uniform(-np.pi, np.pi, (n, 3))
    bt = rng.normal(size=(n, 9))
    ba = rng.random((n, 6, 6)) + 2 * np.eye(6)
    bb = rng.random((n, 6, 1))

    single, solve, batch, bsolve = [], [], [], []
    for _ in range(args.rounds):
        solve.append(best_per_call(lambda: np.linalg.solve(a6, b6), args.number))
        single.append(best_per_call(lambda: model.estimate_wrench(psi, tau), args.number))
        t0 = time.perf_counter()
        np.linalg.solve(ba, bb)
        bsolve.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res = model.estimate_wrench(bp, bt)
        batch.append(time.perf_counter() - t0)

    t_single, t_solve = min(single), min(solve)
    rate, rate_solve = n / min(batch), n / min(bsolve)
    out = {
        "benchmark": "estimate",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "single_estimate_us": round(t_single * 1e6, 2),
        "numpy_solve_6x6_us": round(t_solve * 1e6, 2),
        "single_ratio": round(t_single / t_solve, 2),
        "single_ratio_median": round(
            statistics.median(a / b for a, b in zip(single, solve, strict=True)), 2
        ),
        "single_target_ratio": 5.0,
        "single_ok": t_single / t_solve <= 5.0,
        "batch_samples": n,
        "batch_valid_fraction": float(np.mean(res.valid)),
        "batch_samples_per_s": round(rate),
        "numpy_batched_solve_per_s": round(rate_solve),
        "batch_ratio": round(rate / rate_solve, 3),
        "batch_target_ratio": 0.15,
        "batch_ratio_ok": rate / rate_solve >= 0.15,
        "batch_target_per_s": 300_000,
        "batch_ok": rate >= 300_000,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
