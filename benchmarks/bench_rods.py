"""Benchmark of the rods truth (issue 15 item 2): one equilibrium of the 3-segment robot with
every backbone its own rod, cold and warm-started from a nearby one.

Prints one JSON object. The baseline, measured in the same run and interleaved, is the
composite Cosserat truth at ``hole_fit = 1`` on the same problem (the model the rods truth
cross-checks). The robot is Table II with realistic masses, gravity on and a 25 g weight on
a 25 mm probe (sideways, +x) at the first Table III configuration; the warm start moves
every bend by ``--step-deg``. Run: ``python benchmarks/bench_rods.py``.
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
from continuum_wrench.sim_backend.cosserat import CosseratRobot, solve_by_continuation
from continuum_wrench.sim_backend.plant import Load, truth_robot
from continuum_wrench.sim_backend.rods import RodsRobot


def _stats(values: list[float]) -> dict[str, float]:
    return {"best_ms": 1e3 * min(values), "median_ms": 1e3 * statistics.median(values)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--step-deg", type=float, default=0.2, help="warm-start move per bend")
    args = ap.parse_args()

    arc = RobotModel.reference()
    robot = truth_robot(corrected=False)
    load = Load("weight", mass_g=25.0, direction=(1.0, 0.0, 0.0))

    def wrench(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        return load.wrench_on_end_disk(0.0, rot, pos)

    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    psi[0::2] = np.pi / 2 - psi[0::2]
    step = np.zeros(6)
    step[0::2] = np.radians(args.step_deg)
    q0 = arc.joint_values(psi)
    q1 = arc.joint_values(psi - step)

    t0 = time.perf_counter()
    rods = RodsRobot(robot)
    rods.solve(np.zeros(9))  # the Jacobian's pattern and colouring, once per model
    setup = time.perf_counter() - t0
    comp = CosseratRobot(robot, hole_fit=1.0)
    out: dict[str, list[float]] = {k: [] for k in ("rc", "rw", "cc", "cw")}
    counts: dict[str, list[int]] = {"rc": [], "rw": [], "rw_jac": []}
    for _ in range(args.rounds):
        t = time.perf_counter()
        e0 = rods.solve(q0, wrench)
        out["rc"].append(time.perf_counter() - t)
        counts["rc"].append(e0.iterations)
        t = time.perf_counter()
        e1 = rods.solve(q1, wrench, guess=e0)
        out["rw"].append(time.perf_counter() - t)
        counts["rw"].append(e1.iterations)
        counts["rw_jac"].append(e1.jacobians)
        t = time.perf_counter()
        c0 = solve_by_continuation(comp, q0, wrench, None)
        out["cc"].append(time.perf_counter() - t)
        t = time.perf_counter()
        solve_by_continuation(comp, q1, wrench, c0)
        out["cw"].append(time.perf_counter() - t)
    print(
        json.dumps(
            {
                "benchmark": "rods_equilibrium",
                "machine": platform.machine(),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "scipy": scipy.__version__,
                "unknowns": rods.n_unknowns,
                "setup_s": setup,
                "rods_cold": {**_stats(out["rc"]), "iterations": counts["rc"][-1]},
                "rods_warm": {
                    **_stats(out["rw"]),
                    "iterations": counts["rw"][-1],
                    "jacobians": counts["rw_jac"][-1],
                },
                "baseline_composite_cold": _stats(out["cc"]),
                "baseline_composite_warm": _stats(out["cw"]),
                "warm_ratio_median": statistics.median(out["rw"]) / statistics.median(out["cw"]),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
