"""PNG figures of the experiments (matplotlib, headless Agg backend)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from continuum_wrench.experiments.plots import pyplot
from continuum_wrench.experiments.report import FORCE_COMPONENTS, MOMENT_COMPONENTS, ResultRow

__all__ = [
    "plot_chi_map",
    "plot_error_histogram",
    "plot_sensed_vs_applied",
    "plot_stiffness_map",
]


def plot_sensed_vs_applied(rows: Sequence[ResultRow], path: Path) -> Path:
    """Sensed against applied, one panel per component (fx..fz in g, mx..mz in mN m)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(10, 6.4), dpi=100)
    applied = np.array([r.applied for r in rows])
    sensed = np.array([r.sensed for r in rows])
    labels = [r.config for r in rows]
    configs = list(dict.fromkeys(labels))
    for j, name in enumerate(FORCE_COMPONENTS + MOMENT_COMPONENTS):
        ax = axes[j // 3, j % 3]
        for c in configs:
            sel = np.array([lab == c for lab in labels])
            ax.plot(applied[sel, j], sensed[sel, j], "o", label=c, ms=5)
        lo = float(min(applied[:, j].min(), sensed[:, j].min()))
        hi = float(max(applied[:, j].max(), sensed[:, j].max()))
        pad = 0.05 * (hi - lo) + 1e-3
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "k--", lw=0.8)
        unit = "g" if j < 3 else "mN m"
        ax.set_title(f"{name} [{unit}]")
        ax.set_xlabel("applied")
        ax.set_ylabel("sensed")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Experiment I: sensed against applied wrench")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_error_histogram(rows: Sequence[ResultRow], path: Path) -> Path:
    """Histograms of sensed - applied: force components (g) and moment components (mN m)."""
    plt = pyplot()
    err = np.array([r.error for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), dpi=100)
    for ax, part, unit in ((axes[0], err[:, :3], "g"), (axes[1], err[:, 3:], "mN m")):
        e = part.ravel()
        ax.hist(e, bins=max(5, min(30, e.size // 2)), color="tab:blue", alpha=0.8)
        std = e.std(ddof=1) if e.size > 1 else float("nan")
        ax.set_title(
            f"{'force' if unit == 'g' else 'moment'} error: mean {e.mean():+.2f}, "
            f"std {std:.2f} {unit}"
        )
        ax.set_xlabel(f"sensed - applied [{unit}]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_stiffness_map(
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    stiffness_n_m: np.ndarray,
    path: Path,
    outline_mm: tuple[float, float],
    nodule_mm: tuple[float, float, float] | None = None,
    detected_mm: tuple[float, float] | None = None,
    title: str = "Palpation stiffness map",
) -> Path:
    """Stiffness at the palpation points over the dome's footprint (tissue frame, mm)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=100)
    ok = np.isfinite(stiffness_n_m)
    if np.count_nonzero(ok) >= 3:
        try:
            tri = ax.tricontourf(x_mm[ok], y_mm[ok], stiffness_n_m[ok], levels=14, cmap="magma")
            fig.colorbar(tri, ax=ax, label="stiffness [N/m]")
        except (ValueError, RuntimeError):  # degenerate triangulation: points only
            pass
    sc = ax.scatter(x_mm[ok], y_mm[ok], c=stiffness_n_m[ok], cmap="magma", edgecolors="w", s=40)
    if np.count_nonzero(ok) < 3:
        fig.colorbar(sc, ax=ax, label="stiffness [N/m]")
    if np.any(~ok):
        ax.plot(x_mm[~ok], y_mm[~ok], "kx", label="not measured")
    a, b = outline_mm
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(a * np.cos(t), b * np.sin(t), "k-", lw=0.8)
    if nodule_mm is not None:
        nx, ny, nr = nodule_mm
        ax.plot(nx + nr * np.cos(t), ny + nr * np.sin(t), "c--", lw=1.5, label="true nodule")
    if detected_mm is not None:
        ax.plot(*detected_mm, "c*", ms=16, mec="k", label="detected (max stiffness region)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm] (tissue frame)")
    ax.set_ylabel("y [mm]")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_chi_map(
    x_mm: np.ndarray, y_mm: np.ndarray, chi: np.ndarray, path: Path, outline_mm: tuple[float, float]
) -> Path:
    """The performance index chi (eq. 23) at every palpation point (as the paper's Fig. 3)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=100)
    ok = np.isfinite(chi)
    sc = ax.scatter(x_mm[ok], y_mm[ok], c=chi[ok], cmap="viridis", s=60, edgecolors="k")
    fig.colorbar(sc, ax=ax, label="$\\chi$ (eq. 23, SI)")
    a, b = outline_mm
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(a * np.cos(t), b * np.sin(t), "k-", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm] (tissue frame)")
    ax.set_ylabel("y [mm]")
    ax.set_title("Performance index at the palpation points")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
