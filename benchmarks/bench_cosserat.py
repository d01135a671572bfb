"""Benchmark of the Cosserat truth plant (issue 7: one equilibrium of the 3-segment robot,
warm-started from a nearby one, <= 50 ms on one core, stretch 10 ms; cold start reported).

Prints one JSON object. The baseline, measured in the same run and interleaved, is the
arc plant's equilibrium (``RobotPlant.forces_n`` at a new actuator position: eq. 13 on the
circular-arc model). The robot is Table II with realistic masses, gravity on and a 25 g
weight on a 25 mm probe at the first Table III configuration; the warm start moves every
bend by ``--step-deg``. The background plant is then streamed at 1 kHz while the actuators
move, to measure the update rate reached. Run: ``python benchmarks/bench_cosserat.py``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np
import scipy

from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.cosserat import CosseratRobot
from continuum_wrench.sim_backend.cosserat_plant import CosseratPlant
from continuum_wrench.sim_backend.plant import Load, RobotPlant, truth_robot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--step-deg", type=float, default=0.2, help="warm-start move per bend")
    ap.add_argument("--steps-per-segment", type=int, default=10)
    ap.add_argument("--stream-s", type=float, default=2.0, help="background streaming time")
    args = ap.parse_args()

    arc = RobotModel.reference()
    robot = truth_robot(corrected=False)
    model = CosseratRobot(robot, steps_per_segment=args.steps_per_segment)
    load = Load("weight", mass_g=25.0, direction=(1.0, 0.0, 0.0))

    def wrench(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        return load.wrench_on_end_disk(0.0, rot, pos)

    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    step = np.zeros(6)
    step[0::2] = np.radians(args.step_deg)
    q0 = arc.joint_values(psi)
    q1 = arc.joint_values(psi - step)
    arc_plant = RobotPlant(truth_robot(), [load], update_period_s=0.0)

    cold_t, cold_it, cold_jac = [], [], []
    warm_t, warm_it, warm_jac = [], [], []
    base_t = []
    for r in range(args.rounds):
        t0 = time.perf_counter()
        e0 = model.solve(q0, wrench)
        cold_t.append(time.perf_counter() - t0)
        cold_it.append(e0.iterations)
        cold_jac.append(e0.jacobians)
        t0 = time.perf_counter()
        e1 = model.solve(q1, wrench, guess=e0)
        warm_t.append(time.perf_counter() - t0)
        warm_it.append(e1.iterations)
        warm_jac.append(e1.jacobians)
        qa = q0 if r % 2 else q1
        t0 = time.perf_counter()
        arc_plant.forces_n(r * 10_000_000, qa)
        base_t.append(time.perf_counter() - t0)

    # the background plant streamed at 1 kHz while the actuators move (2 deg/s per bend)
    plant = CosseratPlant(model, [load], update_period_s=0.0, background=True)
    n = int(args.stream_s * 1000)
    start = time.perf_counter()
    late = []
    for k in range(n):
        deadline = start + k * 1e-3
        while (now := time.perf_counter()) < deadline:
            time.sleep(max(0.0, deadline - now - 2e-4))
        t_ns = k * 1_000_000
        bend = np.radians(2.0) * k / 1000.0
        qk = arc.joint_values(psi - np.array([bend, 0, bend, 0, bend, 0]))
        t0 = time.perf_counter()
        plant.forces_n(t_ns, qk)
        late.append(time.perf_counter() - t0)
    wall = time.perf_counter() - start
    stats = plant.stats()
    plant.close()

    warm_ms = min(warm_t) * 1e3
    out = {
        "benchmark": "cosserat",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "steps_per_segment": args.steps_per_segment,
        "warm_start_ms_best": round(warm_ms, 3),
        "warm_start_ms_median": round(statistics.median(warm_t) * 1e3, 3),
        "warm_start_iterations": max(warm_it),
        "warm_start_jacobians": max(warm_jac),
        "warm_start_step_deg": args.step_deg,
        "cold_start_ms_best": round(min(cold_t) * 1e3, 3),
        "cold_start_ms_median": round(statistics.median(cold_t) * 1e3, 3),
        "cold_start_iterations": max(cold_it),
        "cold_start_jacobians": max(cold_jac),
        "baseline_arc_plant_us": round(min(base_t) * 1e6, 2),
        "warm_over_baseline": round(min(warm_t) / min(base_t), 1),
        "target_ms": 50.0,
        "stretch_ms": 10.0,
        "target_ok": warm_ms <= 50.0,
        "stretch_ok": warm_ms <= 10.0,
        "stream_samples": n,
        "stream_wall_s": round(wall, 3),
        "stream_forces_n_max_us": round(max(late) * 1e6, 1),
        "stream_forces_n_p99_us": round(float(np.percentile(late, 99)) * 1e6, 1),
        "stream_solves": int(stats["solves"]),
        "stream_update_rate_hz": round(stats["solves"] / wall, 1),
        "stream_solve_mean_ms": round(stats["solve_mean_ms"], 3),
        "stream_failures": int(stats["failures"]),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
