"""Helpers for the estimation tests: random configurations and small robots."""

from __future__ import annotations

import numpy as np

from continuum_wrench.estimation import RobotModel

TABLE_III_DEG = [
    [60, -45, 30, 0, 10, 150],
    [50, 90, 75, 30, 10, 60],
    [60, -150, 60, 45, 10, 60],
]


def psi_from_bends(bends_deg, deltas_deg) -> np.ndarray:
    """psi [theta_1L, delta_1, ...] from bend angles (deg) and bending-plane angles (deg)."""
    bends = np.radians(np.asarray(bends_deg, float))
    deltas = np.radians(np.asarray(deltas_deg, float))
    psi = np.empty((*bends.shape[:-1], 2 * bends.shape[-1]))
    psi[..., 0::2] = np.pi / 2 - bends
    psi[..., 1::2] = deltas
    return psi


def random_psi(
    rng: np.random.Generator, n: int, lo_deg: float = 5, hi_deg: float = 85, size: int | None = None
) -> np.ndarray:
    shape = (n,) if size is None else (size, n)
    return psi_from_bends(rng.uniform(lo_deg, hi_deg, shape), rng.uniform(-180, 180, shape))


def segment_table(length_m=0.05, outer=0.889e-3, inner=0.762e-3, **extra) -> dict:
    table = {
        "length_m": length_m,
        "outer_diameter_m": outer,
        "inner_diameter_m": inner,
        "youngs_modulus_pa": 62e9,
    }
    table.update(extra)
    return table


def robot(n: int, mass: float = 0.0, corrected: bool = False, **robot_extra) -> RobotModel:
    """An n-segment robot with Table II-like segments (cycled), optional gravity."""
    ref = [
        (0.05, 0.889e-3, 0.762e-3, 1.076, 7.2),
        (0.04, 0.635e-3, 0.508e-3, 1.075, 7.3),
        (0.03, 0.406e-3, 0.0, 1.132, 12.7),
    ]
    segs = []
    for i in range(n):
        L, D, d, k, tc = ref[i % 3]
        segs.append(segment_table(L, D, d, mass_per_length_kg_m=mass, kappa=k, theta_c_deg=tc))
    data = {
        "robot": {"pitch_radius_m": 3e-3, "use_corrections": corrected, **robot_extra},
        "segment": segs,
    }
    return RobotModel.from_dict(data)
