"""Benchmark of the twist-aware estimator (issue 15 item 3: one estimate <= 1 ms, a batch
>= 1e4 samples/s for replay), with the paper's estimator as the baseline in the same run.

Both as the service runs them: ``daq.pipeline`` ``Estimator`` (paper; a new set of
actuator positions every call, so its per-configuration cache never hits) and
``TwistEstimator`` per sample, with new positions every call (``single_us``) and at a hold
(the same positions, new forces: ``single_hold_us``, the paper's terms at q reused);
``block_us_per_sample``: ``TwistModel.estimate_batch`` on blocks of 8-64 samples (a loop
that estimates every few samples at once; a batch gives each sample's own bits); the
batch is ``TwistModel.estimate_batch`` against the paper's
``RobotModel.estimate_wrench_batch`` (with its ``configuration``). ``*_reference_*`` is the
twist estimator's reference path (``method="reference"``, the implementation before the
fast path) in the same run. The twist estimator runs its default kernel (``kernel``:
``"compiled"``, numba, where it imports); ``*_fast_*`` is the numpy fast path
(``method="fast"``, the fallback without numba) in the same run, and
``batch_compiled_fast_same_bits`` whether the two gave the same bits on the whole batch.
``compile_cold_s``/``compile_cached_s``: a fresh process's import and construction of a
``TwistModel`` (its warm-up) with an empty numba cache, then with the one that left.
Rounds are interleaved and the best of each kept. Prints one JSON object, with the load
average.

``--pieces 1 2 3`` adds ``pieces``: for each count of elements per segment (nominal stiffness
of that count, GJ x 3) the default kernel's ``single_us``, ``single_hold_us`` and
``batch_samples_per_s`` (on the first ``--pieces-batch`` samples of the batch) against the
reference's (``method="reference"``, a part of that batch) in the same run, and their
agreement: ``valid_same_fraction``, and on the samples where both converged (residual
< 1e-10) to the same equilibrium (the two start from the paper's estimate at q and at
q - c tau: a few find another) the largest relative deviation of the twist wrench and of
the sensitivities. ``compile_*`` then also times a 3-piece model (the second kernel).
Run: ``python benchmarks/bench_twist.py [--rounds R] [--batch N] [--number K]
[--pieces P ...] [--pieces-batch M] [--no-compile-time]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from continuum_wrench.daq.pipeline import Estimator, TwistEstimator
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import DEFAULT_ITERATIONS, TwistModel, nominal_stiffness


def per_call(fn, qs: np.ndarray, tau: np.ndarray) -> float:
    t0 = time.perf_counter()
    for q in qs:
        fn(q, tau)
    return (time.perf_counter() - t0) / len(qs)


_COMPILE = """
import json, time
t0 = time.perf_counter()
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import TwistModel
t1 = time.perf_counter()
tm = TwistModel(RobotModel.reference())
t2 = time.perf_counter()
tm3 = TwistModel(RobotModel.reference(), pieces=3)
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "construct_s": t2 - t1, "kernel": tm.kernel,
                  "construct3_s": t3 - t2, "kernel3": tm3.kernel}))
"""


def compile_times() -> dict[str, float | str]:
    """A fresh process's import and first TwistModel (the kernel compiled or loaded):
    with an empty numba cache (cold), then with the one it wrote (cached)."""
    out: dict[str, float | str] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for name in ("cold", "cached"):
            run = subprocess.run(
                [sys.executable, "-c", _COMPILE], capture_output=True, text=True, env=env
            )
            got = json.loads(run.stdout.strip().splitlines()[-1])
            out[f"compile_{name}_s"] = got["construct_s"]
            out[f"compile_{name}_import_s"] = got["import_s"]
            out[f"compile_{name}_pieces3_s"] = got["construct3_s"]
            out["compile_kernel"] = got["kernel"]
            out["compile_kernel_pieces3"] = got["kernel3"]
    return out


def pieces_run(
    model: RobotModel, count: int, args: argparse.Namespace, qs, tau, taus, q0, bq, bt
) -> dict[str, object]:
    """The default kernel against the reference with ``count`` elements per segment."""
    stiff = nominal_stiffness(model, pieces=count).scaled(gj=3.0)
    tm = TwistModel(model, stiff, args.iterations)
    ref = TwistModel(model, stiff, args.iterations, method="reference")
    nb = min(len(bq), args.pieces_batch)
    nr = min(nb, max(50, nb // 10))  # the reference: a part
    nsr = max(10, len(qs) // 8)
    single, hold, single_r, batch, batch_r = [], [], [], [], []
    for _ in range(args.rounds):
        single.append(per_call(tm.estimate, qs, tau))
        t0 = time.perf_counter()
        for t in taus:
            tm.estimate(q0, t)
        hold.append((time.perf_counter() - t0) / len(taus))
        single_r.append(per_call(ref.estimate, qs[:nsr], tau))
        t0 = time.perf_counter()
        res = tm.estimate_batch(bq[:nb], bt[:nb])
        batch.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res_r = ref.estimate_batch(bq[:nr], bt[:nr])
        batch_r.append(time.perf_counter() - t0)
    both = (res.residual[:nr] < 1e-10) & (res_r.residual < 1e-10)
    tw, tr = res.twist_wrench[:nr], res_r.twist_wrench
    scale = np.abs(tr).max(axis=1)
    dev = np.abs(tw - tr).max(axis=1) / scale
    same = both & (dev < 1e-6)
    sd = np.abs(res.sensitivity[:nr] - res_r.sensitivity).max(axis=(1, 2))
    sd = sd / np.abs(res_r.sensitivity).max(axis=(1, 2))
    return {
        "kernel": tm.kernel,
        "single_us": min(single) * 1e6,
        "single_hold_us": min(hold) * 1e6,
        "single_reference_us": min(single_r) * 1e6,
        "batch": nb,
        "batch_samples_per_s": nb / min(batch),
        "batch_reference": nr,
        "batch_reference_samples_per_s": nr / min(batch_r),
        "batch_converged_fraction": float(np.mean(res.residual < 1e-4)),
        "batch_reference_converged_fraction": float(np.mean(res_r.residual < 1e-4)),
        "valid_same_fraction": float(np.mean(res.valid[:nr] == res_r.valid)),
        "both_converged": int(both.sum()),
        "same_equilibrium_fraction": float(np.mean(same[both])) if both.any() else None,
        "max_rel_twist_wrench": float(dev[same].max()) if same.any() else None,
        "max_rel_sensitivity": float(sd[same].max()) if same.any() else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--number", type=int, default=200)
    ap.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS)
    ap.add_argument(
        "--no-compile-time", action="store_true", help="skip the cold/cached compile runs"
    )
    ap.add_argument(
        "--pieces", type=int, nargs="+", default=[], help="elements per segment to compare"
    )
    ap.add_argument("--pieces-batch", type=int, default=2000)
    args = ap.parse_args()
    compiled = {} if args.no_compile_time else compile_times()

    model = RobotModel.reference()
    rng = np.random.default_rng(0)
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    q0 = model.joint_values(psi)
    tau = model.backbone_forces(psi, np.array([0.1, -0.2, 0.3, 0.004, -0.002, 0.001])) - 1.0
    qs = q0 + rng.normal(0.0, 1e-6, (args.number, 9))  # every sample its own positions
    stiff = nominal_stiffness(model).scaled(gj=3.0)
    paper = Estimator(model)
    twist = TwistEstimator(model)
    twist.twist = TwistModel(model, stiff, args.iterations)
    twist_fast = TwistEstimator(model)
    twist_fast.twist = TwistModel(model, stiff, args.iterations, method="fast")
    twist_ref = TwistEstimator(model)
    twist_ref.twist = TwistModel(model, stiff, args.iterations, method="reference")
    taus = tau + rng.normal(0.0, 5e-3, (args.number, 9))  # a hold: noisy forces, fixed q

    n = args.batch
    bp = np.empty((n, 6))
    bp[:, 0::2] = np.radians(90.0 - rng.uniform(10, 80, (n, 3)))
    bp[:, 1::2] = rng.uniform(-np.pi, np.pi, (n, 3))
    bq = model.joint_values(bp)
    bt = model.backbone_forces(bp, rng.normal(0, 0.1, (n, 6)) * [1, 1, 1, 0.01, 0.01, 0.01]) - 1
    tm = TwistModel(model, stiff, args.iterations)
    tm_fast = TwistModel(model, stiff, args.iterations, method="fast")
    tm_ref = TwistModel(model, stiff, args.iterations, method="reference")
    nref = min(n, 2000)  # the reference path is slow: a part of the batch

    def hold(fn) -> float:
        t0 = time.perf_counter()
        for t in taus:
            fn(q0, t)
        return (time.perf_counter() - t0) / len(taus)

    def block(size: int) -> float:
        """Per-sample time of estimates in blocks of ``size`` (a live loop that estimates
        every ``size`` samples at once: the same bits as one by one)."""
        m = (min(n, 2048) // size) * size
        t0 = time.perf_counter()
        for i in range(0, m, size):
            tm.estimate_batch(bq[i : i + size], bt[i : i + size])
        return (time.perf_counter() - t0) / m

    load0 = os.getloadavg()
    single_p, single_t, single_h, single_r, batch_p, batch_t, batch_r = ([] for _ in range(7))
    single_f, single_hf, batch_f = [], [], []
    blocks: dict[int, list[float]] = {8: [], 16: [], 32: [], 64: []}
    for _ in range(args.rounds):
        single_p.append(per_call(paper, qs, tau))
        single_t.append(per_call(twist, qs, tau))
        single_f.append(per_call(twist_fast, qs, tau))
        single_h.append(hold(twist))
        single_hf.append(hold(twist_fast))
        single_r.append(per_call(twist_ref, qs[: max(10, len(qs) // 4)], tau))
        for size, times in blocks.items():
            times.append(block(size))
        t0 = time.perf_counter()
        model.estimate_wrench_batch(model.configuration(bq), bt)
        batch_p.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res = tm.estimate_batch(bq, bt)
        batch_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res_fast = tm_fast.estimate_batch(bq, bt)
        batch_f.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res_ref = tm_ref.estimate_batch(bq[:nref], bt[:nref])
        batch_r.append(time.perf_counter() - t0)
    per_pieces = {
        str(p): pieces_run(model, p, args, qs, tau, taus, q0, bq, bt) for p in args.pieces
    }
    t_p, t_t = min(single_p), min(single_t)
    r_p, r_t = n / min(batch_p), n / min(batch_t)
    same = bool(np.all(res.wrench[:nref] == res_ref.wrench))
    fields = ("wrench", "twist_wrench", "curvature", "sensitivity", "model_sensitivity")
    same_fast = all(np.array_equal(getattr(res, f), getattr(res_fast, f)) for f in fields)
    same_fast &= bool(np.all(res.valid == res_fast.valid))
    ok = res.valid & res_fast.valid
    dev = np.abs(res.wrench[ok] - res_fast.wrench[ok]).max() / np.abs(res_fast.wrench[ok]).max()
    print(
        json.dumps(
            {
                "benchmark": "twist_estimator",
                "machine": platform.machine(),
                "python": platform.python_version(),
                "iterations": args.iterations,
                "kernel": tm.kernel,
                "single_us": t_t * 1e6,
                "single_fast_us": min(single_f) * 1e6,
                "single_paper_us": t_p * 1e6,
                "single_ratio_to_paper": t_t / t_p,
                "single_hold_us": min(single_h) * 1e6,
                "single_hold_fast_us": min(single_hf) * 1e6,
                "single_reference_us": min(single_r) * 1e6,
                "single_target_us": 1000.0,
                "block_us_per_sample": {str(b): min(t) * 1e6 for b, t in blocks.items()},
                "batch": n,
                "batch_samples_per_s": r_t,
                "batch_fast_samples_per_s": n / min(batch_f),
                "batch_paper_samples_per_s": r_p,
                "batch_ratio_to_paper": r_t / r_p,
                "batch_reference_samples_per_s": nref / min(batch_r),
                "batch_target_samples_per_s": 1e4,
                "batch_converged_fraction": float(np.mean(res.residual < 1e-4)),
                "batch_reference_converged_fraction": float(np.mean(res_ref.residual < 1e-4)),
                "batch_reference_same_bits": same,
                "batch_compiled_fast_same_bits": bool(same_fast),
                "batch_compiled_fast_max_rel_wrench": float(dev),
                **({"pieces": per_pieces} if per_pieces else {}),
                **compiled,
                "loadavg_1min_before_after": [load0[0], os.getloadavg()[0]],
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
