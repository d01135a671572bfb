"""The cases' outputs (``fidelity.cases``): CSVs of every error, the histograms, the bench
chart and the report section with a paragraph per case on what limits it.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.experiments.fidelity.cases import ESTIMATORS, CaseOptions
from continuum_wrench.experiments.fidelity.study import PAPER
from continuum_wrench.experiments.plots import pyplot

__all__ = ["TARGETS", "cases_markdown", "write_cases"]

#: issue 15's targets for the twist estimator: held-out bench std, grid p95 (g, mN m)
TARGETS = {
    "bench_force_g": 0.5,
    "bench_moment_mNm": 1.0,
    "grid_force_g": 1.5,
    "grid_moment_mNm": 1.5,
}
_COMP = ("fx_g", "fy_g", "fz_g", "mx_mnm", "my_mnm", "mz_mnm")


def _fmt(v: Any) -> str:
    return f"{float(v):.6g}"


def _bench_csv(path: Path, raw: Mapping[tuple[str, float], Mapping[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["truth", "estimator", "friction_gf", "config", "load_g", *_COMP])
        for (truth, f), b in raw.items():
            for est in ESTIMATORS:
                c = b["cal"][est]
                held = c["summary"]["held_out_configs"]
                test = [s for s in b["data"].samples if s.config in held]
                for s, e in zip(test, c["errors"], strict=True):
                    w.writerow([truth, est, _fmt(f), s.config, _fmt(s.load_g), *map(_fmt, e)])


def _grid_csv(path: Path, raw: Mapping[str, Mapping[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        head = ["truth", "estimator", "config", "mass_g", "sideways", "dir_x", "dir_y", "dir_z"]
        w.writerow([*head, *_COMP])
        for truth, g in raw.items():
            for est in ESTIMATORS:
                for r, e in zip(g["rows"], g["estimators"][est]["errors"], strict=True):
                    w.writerow(
                        [truth, est, r["config"], _fmt(r["mass_g"]), int(r["sideways"]),
                         *map(_fmt, r["direction"]), *map(_fmt, e)]
                    )  # fmt: skip


def _log_bins(values: Sequence[np.ndarray], n: int = 40) -> np.ndarray:
    """Log-spaced bins over every estimator's values (so that each one shows)."""
    allv = np.concatenate([v[v > 0] for v in values if v.size]) if values else np.zeros(0)
    if allv.size == 0:
        return np.logspace(-3, 0, n)
    lo = max(float(np.min(allv)), 1e-4)
    hi = max(float(np.max(allv)), lo * 10)
    return np.logspace(math.log10(lo) - 0.05, math.log10(hi) + 0.05, n)


def _plot_grid(path: Path, raw: Mapping[str, Mapping[str, Any]]) -> Path:
    """Per truth, the norm of the force and of the moment error of every grid load, both
    estimators, on log-spaced bins (an estimator 100 x worse shows beside the other)."""
    plt = pyplot()
    truths = list(raw)
    fig, axes = plt.subplots(2, len(truths), figsize=(3.6 * len(truths), 6.4), dpi=110,
                             squeeze=False)  # fmt: skip
    for j, truth in enumerate(truths):
        ests = raw[truth]["estimators"]
        for i, (sl, unit) in enumerate(((slice(0, 3), "g"), (slice(3, 6), "mN m"))):
            ax = axes[i, j]
            vals = [np.linalg.norm(ests[e]["errors"][:, sl], axis=1) for e in ESTIMATORS]
            bins = _log_bins(vals)
            for e, v in zip(ESTIMATORS, vals, strict=True):
                if v.size:
                    p95 = float(np.percentile(v, 95))
                    ax.hist(np.maximum(v, bins[0]), bins=bins, alpha=0.55,
                            label=f"{e} (p95 {p95:.2g})")  # fmt: skip
                    ax.axvline(p95, ls="--", lw=1, color=ax.patches[-1].get_facecolor())
            ax.set_xscale("log")
            ax.set_xlabel(f"|{'force' if i == 0 else 'moment'} error| [{unit}]")
            ax.set_ylabel("loads")
            ax.set_title(truth, fontsize=10)
            ax.legend(fontsize=8)
    fig.suptitle("grid: tared error norms per load (log scale; dashed: p95)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _plot_bench(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Held-out (C3) error std per case with its bootstrap interval, log scale."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2), dpi=110)
    labels = [f"{r['truth']}\n{r['estimator']} {r['friction_gf']:g} gf" for r in rows]
    x = np.arange(len(rows))
    for ax, key, unit, paper in (
        (axes[0], "force_g", "g", PAPER["force_std_g"]),
        (axes[1], "moment_mNm", "mN m", PAPER["moment_std_mnm"]),
    ):
        v = np.array([r[key]["std"] for r in rows])
        lo = np.array([r[key]["ci"]["std"][0] for r in rows])
        hi = np.array([r[key]["ci"]["std"][1] for r in rows])
        colors = ["C0" if r["estimator"] == "paper" else "C1" for r in rows]
        ax.bar(x, np.maximum(v, 1e-4), color=colors, alpha=0.8)
        ax.errorbar(x, np.maximum(v, 1e-4), yerr=[np.maximum(v - lo, 0), np.maximum(hi - v, 0)],
                    fmt="none", ecolor="k", capsize=2)  # fmt: skip
        ax.axhline(paper, color="k", ls=":", lw=1, label="the paper's rig")
        ax.set_yscale("log")
        ax.set_xticks(x, labels, rotation=90, fontsize=6)
        ax.set_ylabel(f"held-out error std [{unit}]")
        ax.legend(fontsize=8)
    fig.suptitle("bench: held-out C3 error std (blue paper, orange twist; 95 % bootstrap)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_cases(out: Path, cases: Mapping[str, Any]) -> dict[str, Path]:
    """CSVs and PNGs of :func:`~continuum_wrench.experiments.fidelity.cases.run_cases`."""
    raw = cases["_raw"]
    files = {}
    if raw["bench"]:
        _bench_csv(out / "cases_bench.csv", raw["bench"])
        files["cases_bench_csv"] = out / "cases_bench.csv"
        files["cases_bench_png"] = _plot_bench(out / "cases_bench.png", cases["bench"])
    _grid_csv(out / "cases_grid.csv", raw["grid"])
    files["cases_grid_csv"] = out / "cases_grid.csv"
    files["cases_grid_png"] = _plot_grid(out / "cases_grid_histograms.png", raw["grid"])
    return files


def _share(sub: Mapping[str, Any] | None) -> str:
    """'share, p95' of a grid subset (well conditioned, twist valid), '' without one."""
    if not sub:
        return ""
    p95 = f"{sub['force_g']['p95']:.3g}" if sub.get("force_g") else "-"
    return f"{100 * sub['fraction']:.0f} %, {p95}"


def _ci(s: Mapping[str, Any], key: str) -> str:
    lo, hi = s["ci"][key]
    return f"{s[key]:.3g} [{lo:.3g}, {hi:.3g}]"


def _limits(
    truth: str, est: str, bench: Sequence[Mapping[str, Any]], grid: Mapping[str, Any] | None
) -> str:
    """A paragraph on what limits one case, from its numbers. The board's floor is the
    paper estimator's held-out std on the arc truth at the lowest friction (the estimator's
    own model: what is left is noise, counts, gains and friction)."""
    parts: list[str] = []
    arc = sorted((r for r in bench if r["truth"] == "arc" and r["estimator"] == "paper"),
                 key=lambda r: r["friction_gf"])  # fmt: skip
    floor = arc[0]["force_std_g"] if arc else None
    rows = sorted((r for r in bench if r["truth"] == truth and r["estimator"] == est),
                  key=lambda r: r["friction_gf"])  # fmt: skip
    if rows:
        lo, hi = rows[0], rows[-1]
        parts.append(
            f"Bench (held-out C3): {lo['force_std_g']:.2f} g / {lo['moment_std_mNm']:.2f} mN m "
            f"at {lo['friction_gf']:g} gf"
            + (
                f", {hi['force_std_g']:.2f} g / {hi['moment_std_mNm']:.2f} mN m at "
                f"{hi['friction_gf']:g} gf"
                if hi is not lo
                else ""
            )
            + "."
        )
        if hi is not lo:
            ratio = hi["force_std_g"] / max(lo["force_std_g"], 1e-9)
            if ratio > 1.5:
                parts.append(
                    f"Friction limits the bench: {ratio:.1f} x the force std at "
                    f"{hi['friction_gf']:g} gf: the reseat leaves every backbone sliding the "
                    "same way into both windows, but stiction holds each reading anywhere "
                    "within its breakaway band, so the tare and the load window keep "
                    "different offsets."
                )
            else:
                parts.append(
                    f"Friction is not what limits it ({ratio:.2f} x from "
                    f"{lo['friction_gf']:g} to {hi['friction_gf']:g} gf)."
                )
        if floor is not None and (truth, est) != ("arc", "paper"):
            over = lo["force_std_g"] / max(floor, 1e-9)
            if over <= 2.0:
                parts.append(
                    f"At {lo['friction_gf']:g} gf it is at the board's floor (the arc truth "
                    f"read by the paper's estimator, its own model: {floor:.2f} g)."
                )
            else:
                parts.append(
                    f"At {lo['friction_gf']:g} gf it is {over:.0f} x the board's floor ("
                    f"{floor:.2f} g, the arc truth read by its own model): the model's form, "
                    "not the board, limits it."
                )
        b0, a0 = lo["before_force_std_g"], lo["force_std_g"]
        if a0 > b0:
            parts.append(
                f"Calibration made C3 worse at {lo['friction_gf']:g} gf ({b0:.2f} -> {a0:.2f} "
                "g): what it fitted on C1/C2 does not carry to C3, so the parameters stand in "
                "for a model form they cannot express."
            )
        else:
            parts.append(
                f"Calibration took C3 from {b0:.2f} to {a0:.2f} g at {lo['friction_gf']:g} gf."
            )
        warn = sum(len(r["calibration_warnings"]) for r in rows)
        if warn:
            parts.append(f"The fits raised {warn} warning(s) (summary.json: calibration_warnings).")
    if grid is not None:
        f, m = grid["force_g"], grid["moment_mNm"]
        parts.append(
            f"Grid ({grid['n']} loads, half of them sideways): p95 {f['p95']:.2f} g / "
            f"{m['p95']:.2f} mN m, max {f['max']:.1f} g."
        )
        if rows and f["std"] > 3 * max(rows[0]["force_std_g"], 1e-9):
            parts.append(
                f"The model form over the workspace limits it: the grid's force std "
                f"({f['std']:.2f} g) is {f['std'] / max(rows[0]['force_std_g'], 1e-9):.0f} x the "
                "bench's, whose fit saw only the Table III poses."
            )
        if f["max"] > 5 * max(f["p95"], 1e-9):
            parts.append(f"A few loads make the max ({f['max'] / f['p95']:.0f} x the p95).")
        wc = grid.get("well_conditioned")
        if wc and wc.get("force_g") and wc["fraction"] < 1.0:
            parts.append(
                f"On the {100 * wc['fraction']:.0f} % of the poses whose eq. (17) is well "
                f"conditioned (condition <= 1e3) the force p95 is {wc['force_g']['p95']:.2f} g: "
                "the rest, near singular poses, set the p95 of the whole grid."
                if wc["force_g"]["p95"] < 0.67 * f["p95"]
                else f"Conditioning is not what sets the p95 (well-conditioned poses: "
                f"{wc['force_g']['p95']:.2f} g)."
            )
        tv = grid.get("twist_valid")
        if est == "twist" and tv and tv["fraction"] < 1.0:
            p95 = f"{tv['force_g']['p95']:.2f} g" if tv.get("force_g") else "none"
            parts.append(
                f"The twist model converged to a stable state (tare and load) on "
                f"{100 * tv['fraction']:.0f} % of the loads (force p95 there {p95}); "
                "elsewhere its estimate is the paper's with the twist fit's kinematic "
                "corrections, which were fitted beside the stiffness and do not suit the "
                "paper's model: those loads set the grid's p95."
            )
        if grid["failures"]:
            parts.append(f"The truth did not solve at {len(grid['failures'])} configuration(s).")
    if est == "twist" and truth != "arc" and rows and grid is not None:
        met = (
            rows[0]["force_std_g"] <= TARGETS["bench_force_g"]
            and rows[0]["moment_std_mNm"] <= TARGETS["bench_moment_mNm"]
            and grid["force_g"]["p95"] <= TARGETS["grid_force_g"]
            and grid["moment_mNm"]["p95"] <= TARGETS["grid_moment_mNm"]
        )
        parts.append(
            "Issue 15's targets (bench <= 0.5 g / 1.0 mN m at 0.3 gf, grid p95 <= 1.5 g / "
            f"1.5 mN m): {'met' if met else 'missed'}."
        )
    if truth == "arc" and est == "paper":
        parts.append(
            "The arc truth is the paper's own model with Table II's corrections: what "
            "remains after the fit is the board (noise, counts, gains) and the friction."
        )
    return " ".join(parts)


def cases_markdown(
    co: CaseOptions, cases: Mapping[str, Any], elapsed_s: float | None = None
) -> list[str]:
    """The report's section on the cases (Markdown lines)."""
    bench, grid = cases["bench"], cases["grid"]
    lines = [
        "## Every truth x every estimator (issue 15)",
        "",
        "Truths: `arc` (the default plant), `cosserat_hole_fit_0` / `cosserat_hole_fit_1` "
        "(`sim://?plant=cosserat&hole_fit=F`), `rods` (`sim://?plant=rods`). Estimators: "
        "`paper` (eqs. 16/17, the baseline) and `twist` (`estimation.twist`). "
        + ("Quick run: a shortened plan and grid. " if co.quick else "")
        + (f"Run time {elapsed_s / 60:.1f} min." if elapsed_s is not None else ""),
        "",
    ]
    if bench:
        lines += [
            "### Bench: Experiment I through the simulated board",
            "",
            "The default bench plan (C1, C2, sideways C1s, C2s; C3 held out) on each truth "
            "through the board's device model (noise 0.5 gf, 12-bit counts, gain/offset "
            "errors, drift, window means) with backbone friction at each level; each "
            "estimator calibrated by the default `calibrate` fit on C1/C1s/C2/C2s. Errors of "
            "C3 (g, mN m): std and mean over components, p95 and max of the norm, 95 % "
            "bootstrap intervals over the loads.",
            "",
            "| truth | estimator | friction gf | force std g | moment std mN m | force p95 g "
            "| force max g | before fit: force std g | twist / paper (force std) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        paper_std = {
            (r["truth"], r["friction_gf"]): r["force_std_g"]
            for r in bench
            if r["estimator"] == "paper"
        }
        for r in bench:
            ratio = r["force_std_g"] / max(
                paper_std.get((r["truth"], r["friction_gf"]), math.nan), 1e-12
            )
            lines.append(
                f"| {r['truth']} | {r['estimator']} | {r['friction_gf']:g} | "
                f"{_ci(r['force_g'], 'std')} | {_ci(r['moment_mNm'], 'std')} | "
                f"{_ci(r['force_g'], 'p95')} | {r['force_g']['max']:.3g} | "
                f"{r['before_force_std_g']:.3g} | "
                + ("baseline" if r["estimator"] == "paper" else f"{ratio:.2f}")
                + " |"
            )
        lines += [
            f"| the paper's rig | | about 10 | {PAPER['force_std_g']:.2f} | "
            f"{PAPER['moment_std_mnm']:.2f} | | | | |",
            "",
            "![bench](cases_bench.png)",
            "",
        ]
    lines += [
        "### Grid",
        "",
        f"{co.n_configs} configurations x {co.loads_per_config} loads (seed {co.seed}; bends "
        f"10-80 deg, any plane; 2-{co.max_load_g:g} g at a {co.probe_length_m * 1e3:g} mm probe, "
        "every second load horizontal), the truth's own forces (no board, no friction), "
        "tared; each estimator as calibrated on that truth's 0.3 gf bench"
        + ("" if bench else " (no bench: uncalibrated)")
        + ".",
        "",
        "| truth | estimator | n | force p95 g | moment p95 mN m | force std g | force mean g "
        "| force max g | moment max mN m | well conditioned: share, force p95 g | twist "
        "valid: share, force p95 g |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in grid:
        lines.append(
            f"| {r['truth']} | {r['estimator']} | {r['n']} | {_ci(r['force_g'], 'p95')} | "
            f"{_ci(r['moment_mNm'], 'p95')} | {_ci(r['force_g'], 'std')} | "
            f"{_ci(r['force_g'], 'mean')} | {r['force_g']['max']:.3g} | "
            f"{r['moment_mNm']['max']:.3g} | {_share(r.get('well_conditioned'))} | "
            f"{_share(r.get('twist_valid'))} |"
        )
    lines += [
        "",
        "![grid histograms](cases_grid_histograms.png)",
        "",
        "### What limits each case",
        "",
    ]
    gmap = {(r["truth"], r["estimator"]): r for r in grid}
    for truth in co.truths:
        for est in ESTIMATORS:
            lines += [
                f"**{truth}, {est}.** " + _limits(truth, est, bench, gmap.get((truth, est))),
                "",
            ]
    timing = cases.get("timing_s", {})
    if timing:
        lines += ["Run times (s): " + ", ".join(f"{k} {v:.1f}" for k, v in timing.items()), ""]
    return lines
