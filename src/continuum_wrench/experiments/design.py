"""Design studies with the performance index (eq. 23): the paper's Fig. 4 maps and charts.

Pure computations returning arrays; plotting lives in :mod:`continuum_wrench.experiments.plots`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel, Segment

__all__ = [
    "DesignChart",
    "IndexMap",
    "design_chart",
    "index_map",
    "single_segment_robot",
    "variable_index",
]

Array = NDArray[np.float64]


def single_segment_robot(
    length_m: float = 0.050,
    pitch_radius_m: float = 3.0e-3,
    outer_diameter_m: float = 0.889e-3,
    inner_diameter_m: float = 0.762e-3,
) -> RobotModel:
    """The paper's one-segment design-study robot (Table II segment 1 by default)."""
    seg = Segment(length_m, outer_diameter_m, inner_diameter_m, 62.0e9, 0.0, math.pi / 2)
    return RobotModel((seg,), pitch_radius_m, name="single-segment")


def variable_index(name: str, n_segments: int) -> int:
    """Position in psi of a variable named ``theta<t>`` or ``delta<t>`` (t from 1)."""
    for prefix, offset in (("theta", 0), ("delta", 1)):
        if name.startswith(prefix) and name[len(prefix) :].isdigit():
            t = int(name[len(prefix) :])
            if 1 <= t <= n_segments:
                return 2 * (t - 1) + offset
    raise InputError(
        f"unknown configuration variable {name!r}; use theta1..theta{n_segments} "
        f"or delta1..delta{n_segments}"
    )


@dataclass(frozen=True)
class IndexMap:
    """chi over a grid of two configuration variables (degrees)."""

    x_name: str
    y_name: str
    x_deg: Array  # (nx,)
    y_deg: Array  # (ny,)
    chi: Array  # (ny, nx)
    length_unit_m: float


def index_map(
    model: RobotModel,
    base_psi: Array,
    x_name: str,
    y_name: str,
    x_deg: Array,
    y_deg: Array,
    length_unit_m: float,
) -> IndexMap:
    """chi (eq. 23) on the grid x_deg x y_deg with the other variables fixed at base_psi."""
    ix = variable_index(x_name, model.n_segments)
    iy = variable_index(y_name, model.n_segments)
    if ix == iy:
        raise InputError("the two axes of an index map must be different variables")
    gx, gy = np.meshgrid(np.radians(x_deg), np.radians(y_deg))
    psi = np.broadcast_to(np.asarray(base_psi, float), (*gx.shape, 2 * model.n_segments)).copy()
    psi[..., ix] = gx
    psi[..., iy] = gy
    chi = model.performance_index(psi, length_unit=length_unit_m)
    return IndexMap(
        x_name, y_name, np.asarray(x_deg, float), np.asarray(y_deg, float), chi, length_unit_m
    )


@dataclass(frozen=True)
class DesignChart:
    """chi against theta_1L for several L/r ratios (the paper's Fig. 4b)."""

    theta_deg: Array  # (nt,)
    ratios: Array  # (nr,)
    chi: Array  # (nr, nt)
    pitch_radius_m: float
    delta_deg: float
    length_unit_m: float


def design_chart(
    ratios: Array,
    theta_deg: Array,
    pitch_radius_m: float = 3.0e-3,
    delta_deg: float = 0.0,
    length_unit_m: float = 1e-3,
    template: RobotModel | None = None,
) -> DesignChart:
    """chi of a single segment of length L = ratio * r, over theta_1L, for each ratio."""
    base = template or single_segment_robot(pitch_radius_m=pitch_radius_m)
    rows = []
    for ratio in np.asarray(ratios, float):
        if not ratio > 0:
            raise InputError(f"L/r ratios must be positive, got {ratio:g}")
        seg = replace(base.segments[0], length_m=float(ratio * pitch_radius_m))
        model = replace(base, segments=(seg,), pitch_radius_m=pitch_radius_m)
        psi = np.stack(
            [np.radians(theta_deg), np.full(len(theta_deg), np.radians(delta_deg))], axis=-1
        )
        rows.append(model.performance_index(psi, length_unit=length_unit_m))
    return DesignChart(
        np.asarray(theta_deg, float),
        np.asarray(ratios, float),
        np.array(rows),
        pitch_radius_m,
        delta_deg,
        length_unit_m,
    )
