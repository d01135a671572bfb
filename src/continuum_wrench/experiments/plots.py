"""PNG figures for people to look at (matplotlib, headless Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.experiments.design import DesignChart, IndexMap

__all__ = ["finite_range", "plot_design_chart", "plot_index_map"]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the headless Agg backend (imported on first use: the
    package loads without matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _axis_label(name: str) -> str:
    kind, t = name[:5], name[5:]
    return f"$\\theta_{{{t}L}}$ [deg]" if kind == "theta" else f"$\\delta_{{{t}}}$ [deg]"


def plot_index_map(m: IndexMap, path: Path, title: str) -> Path:
    """Heat map of chi over the grid (as the paper's Fig. 4a)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=110)
    mesh = ax.pcolormesh(m.x_deg, m.y_deg, m.chi, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=f"$\\chi$ (eq. 23, unit {m.length_unit_m:g} m)")
    ax.set_xlabel(_axis_label(m.x_name))
    ax.set_ylabel(_axis_label(m.y_name))
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_design_chart(c: DesignChart, path: Path, title: str) -> Path:
    """chi against theta_1L, one line per L/r (as the paper's Fig. 4b)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=110)
    for ratio, chi in zip(c.ratios, c.chi, strict=True):
        ax.plot(c.theta_deg, chi, label=f"L/r = {ratio:g}")
    ax.set_xlabel("$\\theta_{1L}$ [deg] (90 = straight)")
    ax.set_ylabel(f"$\\chi$ (eq. 23, unit {c.length_unit_m:g} m)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def finite_range(values: np.ndarray) -> tuple[float, float]:
    """(min, max) of the finite entries (for summaries)."""
    v = values[np.isfinite(values)]
    return (float(v.min()), float(v.max())) if v.size else (float("nan"), float("nan"))
