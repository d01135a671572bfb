"""The fidelity study's outputs (package doc): ``fidelity.csv``, ``bench.csv``,
``summary.json``, ``report.md``, the PNG maps and histograms.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.experiments.fidelity.case_output import cases_markdown, write_cases
from continuum_wrench.experiments.fidelity.cases import CaseOptions, case_steps, run_cases
from continuum_wrench.experiments.fidelity.study import (
    BENCH_CONFIGS_DEG,
    MODELS,
    PAPER,
    WELL_CONDITIONED,
    FidelityOptions,
    run_bench,
    run_grid,
)
from continuum_wrench.experiments.plots import pyplot
from continuum_wrench.experiments.report import jsonable
from continuum_wrench.progress import Progress

__all__ = ["report_markdown", "write_study"]


def _fmt(v: Any) -> str:
    return f"{float(v):.6g}"


def _write_grid_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    comp = ("fx_g", "fy_g", "fz_g", "mx_mnm", "my_mnm", "mz_mnm")
    head = ["config", *[f"psi{i + 1}_deg" for i in range(6)], "mass_g", "dir_x", "dir_y", "dir_z"]
    head += [f"applied_{c}" for c in comp]
    for k in MODELS:
        for kind in ("tared", "raw", "bound"):
            head += [f"{k}_{kind}_{c}" for c in comp]
        head.append(f"{k}_condition")
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        for r in rows:
            line = [
                r["config"],
                *map(_fmt, r["psi_deg"]),
                _fmt(r["mass_g"]),
                *map(_fmt, r["direction"]),
            ]
            line += list(map(_fmt, r["applied"]))
            for k in MODELS:
                for kind in ("tared", "raw", "bound"):
                    line += list(map(_fmt, r[f"{k}_{kind}"]))
                line.append(_fmt(r[f"{k}_condition"]))
            w.writerow(line)


def _write_bench_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    comp = ("fx_g", "fy_g", "fz_g", "mx_mnm", "my_mnm", "mz_mnm")
    keys = [k for k in ("ideal", "corrected", "calibrated") if rows and f"{k}_sensed" in rows[0]]
    head = ["config", "load_g", *[f"applied_{c}" for c in comp]]
    for k in keys:
        head += [f"{k}_sensed_{c}" for c in comp] + [f"{k}_error_{c}" for c in comp]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        for r in rows:
            line = [r["config"], _fmt(r["load_g"]), *map(_fmt, r["applied"])]
            for k in keys:
                line += list(map(_fmt, r[f"{k}_sensed"])) + list(map(_fmt, r[f"{k}_error"]))
            w.writerow(line)


def _plot_maps(path: Path, per_config: Sequence[dict[str, Any]], what: str, unit: str) -> Path:
    """Tip positions of the configurations (top and side view) coloured by the RMS error."""
    plt = pyplot()
    tips = np.array([c["tip_m"] for c in per_config]) * 1e3
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 7.6), dpi=110)
    from matplotlib.colors import LogNorm

    vals = {k: np.array([c[f"{k}_{what}"] for c in per_config]) for k in MODELS}
    vmax = max(float(np.max(v)) for v in vals.values())
    vmin = max(min(float(np.min(v)) for v in vals.values()), 1e-3)
    norm = LogNorm(vmin=vmin, vmax=max(vmax, 10 * vmin))  # outliers near singular poses
    for col, k in enumerate(MODELS):
        for row, (i, j, label) in enumerate(((0, 1, "y"), (0, 2, "z"))):
            ax = axes[row, col]
            x = tips[:, i] if row == 0 else np.hypot(tips[:, 0], tips[:, 1])
            sc = ax.scatter(
                x, tips[:, j], c=np.maximum(vals[k], vmin), cmap="viridis", norm=norm, s=40
            )
            ax.set_xlabel("tip x [mm]" if row == 0 else "tip radius [mm]")
            ax.set_ylabel(f"tip {label} [mm]")
            ax.set_title(f"{k} estimator")
            ax.set_aspect("equal", adjustable="datalim")
            fig.colorbar(sc, ax=ax, label=f"RMS {unit}")
    fig.suptitle(f"tared {what.split('_')[0]} error over the workspace (Cosserat truth)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plot_histograms(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8), dpi=110)
    for k in MODELS:
        err = np.array([r[f"{k}_tared"] for r in rows])
        axes[0].hist(err[:, :3].ravel(), bins=40, alpha=0.6, label=k)
        axes[1].hist(err[:, 3:].ravel(), bins=40, alpha=0.6, label=k)
    axes[0].set_xlabel("force error per component [g]")
    axes[1].set_xlabel("moment error per component [mN m]")
    for ax in axes:
        ax.set_ylabel("count")
        ax.legend()
    fig.suptitle("tared estimation errors against the Cosserat truth")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _row_md(name: str, s: dict[str, float]) -> str:
    return (
        f"| {name} | {s['mean']:+.2f} | {s['std']:.2f} | {s['median_abs']:.2f} | "
        f"{s['rms']:.2f} | {s['max_abs']:.2f} |"
    )


def report_markdown(o: FidelityOptions, grid: dict[str, Any], bench: dict[str, Any] | None) -> str:
    """The study's report (Markdown)."""
    gs = grid["summary"]
    lines = [
        "# Fidelity study: the paper's estimator against a Cosserat-rod truth",
        "",
        "Truth: static Cosserat model of the Table II robot (composite cross-section, "
        "`docs/cosserat.md`), NiTi axial compliance"
        + (f" x{1 / o.axial_stiffness_scale:g}" if o.axial_stiffness_scale != 1.0 else "")
        + f", torsional stiffness x{o.torsional_stiffness_scale:g} of the tubes' G J"
        + f", gravity {'on (realistic masses)' if o.gravity else 'off'}, "
        f"{o.steps_per_segment} RK4 steps per segment. Estimator: eq. (17), ideal "
        "(`RobotModel.reference()`) and corrected (Table II kappa, theta_c), at the "
        "configuration its own model gives for the actuator positions.",
        "",
        f"## Grid: {gs['n_configs']} configurations x {o.loads_per_config} loads",
        "",
        f"Bends 10-80 deg, any bending plane (seed {o.seed}); weights 0-{o.max_load_g:g} g in "
        f"random directions at a {o.probe_length_m * 1e3:g} mm probe. Errors over all "
        "components. *Tared*: minus the estimate of the unloaded robot at the same actuator "
        "positions (what a bench does); *raw*: the estimate itself. No load-cell noise or "
        "friction here: only the model-form error.",
        "",
        "| | mean | std | median abs | RMS | max abs |",
        "|---|---|---|---|---|---|",
    ]
    for k in MODELS:
        s = gs[k]
        lines.append(_row_md(f"{k}, tared force [g]", s["tared_force_g"]))
        lines.append(_row_md(f"{k}, tared moment [mN m]", s["tared_moment_mnm"]))
    for k in MODELS:
        s = gs[k]
        if "tared_force_g_well_conditioned" in s:
            share = 100 * s["well_conditioned_fraction"]
            tag = f"{k}, condition <= {WELL_CONDITIONED:g} ({share:.0f} %)"
            lines.append(_row_md(f"{tag}, tared force [g]", s["tared_force_g_well_conditioned"]))
            lines.append(
                _row_md(f"{tag}, tared moment [mN m]", s["tared_moment_mnm_well_conditioned"])
            )
    for k in MODELS:
        s = gs[k]
        lines.append(_row_md(f"{k}, raw force [g]", s["raw_force_g"]))
        lines.append(_row_md(f"{k}, raw moment [mN m]", s["raw_moment_mnm"]))
    lines += [
        f"| paper (Experiment I), force [g] | {PAPER['force_mean_g']:+.2f} | "
        f"{PAPER['force_std_g']:.2f} | | | |",
        f"| paper (Experiment I), moment [mN m] | {PAPER['moment_mean_mnm']:+.2f} | "
        f"{PAPER['moment_std_mnm']:.2f} | | | |",
        "",
        f"Fraction of error components within the eq. (22) per-component bound for a "
        f"load-cell error of {gs['tau_error_g']:.2g} g: "
        + ", ".join(
            f"{k} {100 * gs[k]['within_eq22_tared']:.0f} % tared / "
            f"{100 * gs[k]['within_eq22_raw']:.0f} % raw"
            for k in MODELS
        )
        + ". The bound describes load-cell error; the rest is model error it does not cover.",
        "",
        "![force error map](map_force_error.png)",
        "",
        "![moment error map](map_moment_error.png)",
        "",
        "![histograms](error_histograms.png)",
        "",
    ]
    if bench is not None:
        bs = bench["summary"]
        lines += [
            "## Bench: Experiment I default plan on the Cosserat plant",
            "",
            "C1-C3 of Table III, 15/25/35/45 g pulled along -z at the probe tip; the plant with "
            "its backbone friction; sensed = loaded - tare estimate (`bench.csv`).",
            "",
            "| | mean | std | median abs | RMS | max abs |",
            "|---|---|---|---|---|---|",
        ]
        for k in ("ideal", "corrected", "calibrated"):
            if k in bs:
                lines.append(_row_md(f"{k}, force [g]", bs[k]["force_g"]))
                lines.append(_row_md(f"{k}, moment [mN m]", bs[k]["moment_mnm"]))
        lines.append("")
        if bs["calibration"] == "fitted":
            info = bs["calibration_fit"]
            lines.append(
                f"Calibration: kappa_t, theta_tc fitted (`estimation.calibration`) on "
                f"{len(info['configs'])} other configurations x 4 weights: kappa = "
                + ", ".join(f"{v:.3f}" for v in info["kappa"])
                + "; theta_c = "
                + ", ".join(f"{v:.2f}" for v in info["theta_c_deg"])
                + " deg."
            )
        else:
            lines.append(f"Calibration: {bs['calibration']}.")
        lines.append("")
    return "\n".join(lines)


def write_study(
    o: FidelityOptions,
    out: Path,
    progress: Progress | None = None,
    cases: CaseOptions | None = None,
    first_order: bool = True,
) -> dict[str, Any]:
    """Run the study and write CSV, JSON, Markdown and PNGs to ``out``; the summary.

    Without ``cases``: the first-order part only (the grid and bench of the paper's ideal
    and corrected estimator against the first-order Cosserat truth), its summary as ever.
    With ``cases`` (``fidelity.cases``, every truth x every estimator): the summary's
    ``bench`` and ``grid`` are the cases' rows (the study's JSON contract), the first-order
    part's summary moves to ``first_order`` (None when ``first_order`` is False).
    ``progress`` counts configurations: the grids', the benches' and the calibration's.
    """
    t_start = time.perf_counter()
    run_first = first_order or cases is None
    if progress is not None:
        total = 0
        if run_first:
            bench_configs = len(BENCH_CONFIGS_DEG) + o.calibration_configs
            total += o.n_configs + (bench_configs if o.bench else 0)
        if cases is not None:
            total += case_steps(cases)
        progress.set_total(total)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    first: dict[str, Any] | None = None
    grid = bench = None
    if run_first:
        grid = run_grid(o, progress)
        bench = run_bench(o, progress) if o.bench else None
        _write_grid_csv(out / "fidelity.csv", grid["rows"])
        files["grid_csv"] = out / "fidelity.csv"
        if bench is not None:
            _write_bench_csv(out / "bench.csv", bench["rows"])
            files["bench_csv"] = out / "bench.csv"
        files["force_map_png"] = _plot_maps(
            out / "map_force_error.png", grid["per_config"], "force_rms_g", "force error [g]"
        )
        files["moment_map_png"] = _plot_maps(
            out / "map_moment_error.png",
            grid["per_config"],
            "moment_rms_mnm",
            "moment error [mN m]",
        )
        files["histogram_png"] = _plot_histograms(out / "error_histograms.png", grid["rows"])
        first = {
            "grid": grid["summary"],
            "bench": None if bench is None else bench["summary"],
        }
    case_result = None
    if cases is not None:
        case_result = run_cases(cases, progress)
        files.update(write_cases(out, case_result))
    elapsed = time.perf_counter() - t_start
    text: list[str] = []
    if case_result is not None and cases is not None:
        text += [
            "# Fidelity study",
            "",
            *cases_markdown(cases, case_result, elapsed),
        ]
    if grid is not None:
        legacy = report_markdown(o, grid, bench)
        if text:
            legacy = legacy.replace(
                "# Fidelity study: the paper's estimator against a Cosserat-rod truth",
                "## First-order part: the paper's estimator against the first-order Cosserat truth",
            ).replace("\n## ", "\n### ")
        text.append(legacy)
    (out / "report.md").write_text("\n".join(text), encoding="utf-8")
    files["report"] = out / "report.md"
    summary: dict[str, Any] = {"options": asdict(o)}
    if case_result is None:
        assert first is not None
        summary.update(first)
    else:
        assert cases is not None
        summary.update(
            {
                "bench": case_result["bench"],
                "grid": case_result["grid"],
                "first_order": first,
                "case_options": asdict(cases),
                "timing_s": case_result["timing_s"],
            }
        )
    summary["elapsed_s"] = elapsed
    summary["paper"] = PAPER
    summary["files"] = {k: str(v) for k, v in files.items()}
    (out / "summary.json").write_text(
        json.dumps(summary, indent=2, default=jsonable, allow_nan=True) + "\n", encoding="utf-8"
    )
    return summary
