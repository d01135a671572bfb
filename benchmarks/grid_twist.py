"""Grid check of a calibrated estimator against a truth (issue 15 item 3 targets: grid p95
<= 1.5 g and <= 1.5 mN m): random configurations (bends 10-80 deg) x random loads (0-50 g
in random directions, sideways included) at the 25 mm probe, the truth's backbone forces
read directly (no device), tared at each configuration; both estimators, the paper's and
the twist one, with the kinematics (and stiffness) of a calibration file. Besides the
converged fraction, the fraction whose tare and load estimates are on the truth's branch
(every segment's twist angle within BRANCH_RAD of the truth's end disks): the reduced
model has buckled-twist equilibria, converged and stable, off the truth's.
Prints one JSON object. Run:
``python benchmarks/grid_twist.py --truth cosserat_hole_fit_1 --calibration cal.toml
[--paper-calibration cal_paper.toml] [--configs 12] [--loads 4]``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace

import numpy as np

from continuum_wrench.actuation.units import Calibration
from continuum_wrench.constants import G0
from continuum_wrench.errors import ConvergenceError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import DEFAULT_ITERATIONS, TwistModel, TwistStiffness
from continuum_wrench.sim_backend.cosserat import CosseratRobot, solve_by_continuation
from continuum_wrench.sim_backend.plant import Load, truth_robot
from continuum_wrench.sim_backend.rods import RodsRobot

SCALE = np.array([1e3 / G0] * 3 + [1e3] * 3)
#: a twist estimate is on the truth's branch when every segment's twist angle is within
#: this of the truth's (rad): off-model forces give the reduced model buckled-twist
#: equilibria, converged and stable, that the Newton starts can land on
BRANCH_RAD = 0.1


def twist_angles(disk_rot) -> np.ndarray:
    """Each segment's twist angle (rad): the z component of the rotation vector of its end
    disk relative to its base disk (disk_rot (n, 3, 3), the end disks in the base frame)."""
    out, prev = [], np.eye(3)
    for rot in disk_rot:
        rel = prev.T @ rot
        c = min(1.0, max(-1.0, (np.trace(rel) - 1.0) / 2.0))
        th = math.acos(c)
        f = 0.5 if th < 1e-6 else th / (2.0 * math.sin(th))
        out.append(f * (rel[1, 0] - rel[0, 1]))
        prev = rot
    return np.array(out)


def truth(name: str):
    robot = truth_robot(corrected=False, gravity=True)
    if name == "rods":
        return RodsRobot(robot)
    return CosseratRobot(robot, hole_fit=float(name.rsplit("_", 1)[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--calibration", required=True)
    ap.add_argument("--paper-calibration")
    ap.add_argument("--configs", type=int, default=12)
    ap.add_argument("--loads", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--pieces",
        type=int,
        default=None,
        help="elements per segment (default: the "
        "calibration's [twist] pieces; with --truth-stiffness 1)",
    )
    ap.add_argument("--iterations", type=int, default=DEFAULT_ITERATIONS)
    ap.add_argument("--method", default="fast", choices=("compiled", "fast", "reference"))
    ap.add_argument(
        "--truth-stiffness",
        action="store_true",
        help="the twist estimator with the Cosserat truth's own EI, GJ and E A (the model "
        "floor; cosserat truths only) and no kinematic corrections",
    )
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    base = RobotModel.reference()
    loose = replace(base, segments=tuple(replace(s, bend_limit_rad=3.1) for s in base.segments))
    cal = Calibration.from_toml(args.calibration)
    if args.truth_stiffness:  # the calibration gives the paper estimator's kinematics only
        cr = truth(args.truth)
        comp = tuple((1.0 / cr.axial_stiffness_n_m[::3]).tolist())
        st = TwistStiffness(
            cr.bending_stiffness_nm2, cr.torsional_stiffness_nm2, comp, args.pieces or 1
        )
        tmodel = loose
    elif cal.twist is None:
        ap.error(f"{args.calibration} has no [twist] table (calibrate --estimator twist)")
    else:
        tw = cal.twist
        st = TwistStiffness.of_table(tw)
        tmodel = cal.apply_kinematics(loose)
    twist = TwistModel(tmodel, st, args.iterations, args.pieces, args.method)
    pcal = Calibration.from_toml(args.paper_calibration) if args.paper_calibration else cal
    paper = pcal.apply_kinematics(loose)
    plant = truth(args.truth)
    err = {"paper": [], "twist": []}
    failures = 0
    conv: list[bool] = []
    branch: list[bool] = []  # converged, and the tare's and the load's on the truth's branch
    t0 = time.perf_counter()
    for _ in range(args.configs):
        psi = np.empty(6)
        psi[0::2] = np.pi / 2 - np.radians(rng.uniform(10, 80, 3))
        psi[1::2] = np.radians(rng.uniform(-180, 180, 3))
        q = base.joint_values(psi)
        try:
            eq0 = plant.solve(q)
        except ConvergenceError:  # a truth that does not converge is counted
            failures += args.loads
            continue
        tare_p = paper.estimate_wrench(paper.configuration(q), eq0.tau).wrench
        rt0 = twist.estimate(q, eq0.tau)
        tare_t = rt0.wrench
        lengths = np.array([sg.length_m for sg in base.segments])
        off0 = np.max(np.abs(rt0.curvature[:, 2] * lengths - twist_angles(eq0.disk_rot)))
        for _ in range(args.loads):
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            load = Load("weight", mass_g=float(rng.uniform(0, 50)), direction=tuple(d),
                        probe_length_m=0.025)  # fmt: skip

            def wrench(rot, pos, ld=load):
                return ld.wrench_on_end_disk(0.0, rot, pos)

            try:
                eq = solve_by_continuation(plant, q, wrench, eq0)
            except ConvergenceError:
                failures += 1
                continue
            wp = paper.estimate_wrench(paper.configuration(q), eq.tau).wrench - tare_p
            rt = twist.estimate(q, eq.tau)
            conv.append(bool(rt.residual < 1e-4))
            off = np.max(np.abs(rt.curvature[:, 2] * lengths - twist_angles(eq.disk_rot)))
            branch.append(bool(off0 < BRANCH_RAD and off < BRANCH_RAD and conv[-1]))
            wt = rt.wrench - tare_t
            err["paper"].append((wp - eq.wrench) * SCALE)
            err["twist"].append((wt - eq.wrench) * SCALE)
    out = {"truth": args.truth, "n": len(err["twist"]), "failures": failures,
           "iterations": args.iterations, "method": args.method,
           "elapsed_s": time.perf_counter() - t0,
           "twist_converged_fraction": float(np.mean(conv)),
           "twist_truth_branch_fraction": float(np.mean(branch))}  # fmt: skip
    ok = np.array(conv)
    err["twist_converged"] = [e for e, c in zip(err["twist"], ok, strict=True) if c]
    err["twist_truth_branch"] = [e for e, c in zip(err["twist"], branch, strict=True) if c]
    for k, e in err.items():
        a = np.array(e)
        if a.size == 0:
            out[k] = None
            continue
        out[k] = {
            "force_p95_g": float(np.percentile(np.abs(a[:, :3]), 95)),
            "moment_p95_mNm": float(np.percentile(np.abs(a[:, 3:]), 95)),
            "force_std_g": float(np.std(a[:, :3])),
            "moment_std_mNm": float(np.std(a[:, 3:])),
            "force_max_g": float(np.max(np.abs(a[:, :3]))),
        }
    print(json.dumps(out, indent=2, default=lambda v: None if math.isnan(v) else v))


if __name__ == "__main__":
    main()
