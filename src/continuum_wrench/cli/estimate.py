"""``continuum-wrench estimate``: one wrench estimate from a configuration and forces."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from continuum_wrench.cli._common import (
    add_args,
    add_model_args,
    float_list,
    load_model,
    non_negative_float,
    print_json,
    psi_rad,
)
from continuum_wrench.constants import G0
from continuum_wrench.errors import InputError

__all__ = ["register"]


def register(sub: Any) -> None:
    p = sub.add_parser("estimate", help="one wrench estimate (eqs. 16/17), for scripts")
    add_args(p, "psi_deg")
    p.add_argument(
        "--tau-n",
        type=float_list,
        required=True,
        metavar="LIST",
        help="backbone forces in N, 3 per segment, positive in compression",
    )
    p.add_argument(
        "--prior",
        type=float_list,
        metavar="W",
        help="prior wrench fx,fy,fz,mx,my,mz (N, N m) for eq. (16)",
    )
    p.add_argument(
        "--tau-error-n",
        type=non_negative_float,
        default=None,
        metavar="E",
        help="per-channel load-cell error for the eq. (22) bound (default: model)",
    )
    add_model_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run)


#: the largest backbone force ``--tau-n`` takes (a NiTi backbone breaks far below it)
MAX_BACKBONE_FORCE_N = 1e4


def run(args: argparse.Namespace) -> int:
    model = load_model(args)
    psi = psi_rad(model, args.psi_deg)
    if len(args.tau_n) != model.n_joints:
        raise InputError(f"--tau-n needs {model.n_joints} values, got {len(args.tau_n)}")
    if args.prior is not None and len(args.prior) != 6:
        raise InputError(f"--prior needs 6 values, got {len(args.prior)}")
    big = [t for t in args.tau_n if abs(t) > MAX_BACKBONE_FORCE_N]
    if big:  # past any backbone's strength; 1e308 would overflow to a NaN wrench
        raise InputError(
            f"--tau-n {big[0]:g} N is beyond {MAX_BACKBONE_FORCE_N:g} N (no backbone carries it)"
        )
    res = model.estimate_wrench(
        psi, np.array(args.tau_n), prior=args.prior, tau_error_n=args.tau_error_n
    )
    w = np.asarray(res.wrench, float)
    fb, mb = res.error_bound()
    out = {
        "wrench": w.tolist(),
        "valid": bool(res.valid),
        "condition": float(res.condition),
        "force_g": (w[:3] / G0 * 1e3).tolist(),
        "moment_mNm": (w[3:] * 1e3).tolist(),
        "force_bound_n": float(fb),
        "moment_bound_nm": float(mb),
        "tau_error_n": float(np.max(np.asarray(res.tau_error_n))),
    }
    if args.json:
        print_json(out)
        return 0
    names = ("fx", "fy", "fz", "mx", "my", "mz")
    print(f"valid      {out['valid']}   (eq. {'17' if out['valid'] else '16, with the prior'})")
    print(f"condition  {out['condition']:.4g}")
    for i in range(3):
        print(f"{names[i]}  {w[i]: .6f} N   {out['force_g'][i]: 9.3f} g")
    for i in range(3):
        print(f"{names[3 + i]}  {w[3 + i]: .6f} N m {out['moment_mNm'][i]: 9.3f} mN m")
    print(
        f"eq. 22 bound for {out['tau_error_n']:g} N per channel: |df| <= {fb:.4g} N, "
        f"|dm| <= {mb:.4g} N m"
    )
    return 0
