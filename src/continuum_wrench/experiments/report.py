"""Experiment I statistics: sensed against applied wrench from a ``results.csv``.

The bench run (``experiments.bench``) writes one row per calibration load; the same file
can be typed by hand from a real experiment. Columns (exactly these, any order; forces in
grams-force, moments in mN m, both in the base frame {b1}, as the paper's Table III)::

    config,load_g,fx_applied_g,fy_applied_g,fz_applied_g,mx_applied_mNm,my_applied_mNm,
    mz_applied_mNm,fx_sensed_g,fy_sensed_g,fz_sensed_g,mx_sensed_mNm,my_sensed_mNm,
    mz_sensed_mNm

The statistics are those the paper reports (Section VI): over all force components of all
rows the mean and standard deviation (ddof = 1) of sensed - applied in grams, the same for
the moment components in mN m; plus per-component and per-configuration breakdowns, RMS,
max |error|, and rows whose error is more than 3 standard deviations from the mean
(outliers). Pure: :func:`read_results` does the only I/O.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.errors import DataFileError

__all__ = [
    "COLUMNS",
    "FORCE_COMPONENTS",
    "MOMENT_COMPONENTS",
    "ResultRow",
    "error_stats",
    "jsonable",
    "parse_results",
    "read_results",
    "report_markdown",
    "results_csv",
]

FORCE_COMPONENTS = ("fx", "fy", "fz")
MOMENT_COMPONENTS = ("mx", "my", "mz")
_APPLIED = tuple(f"{c}_applied_g" for c in FORCE_COMPONENTS) + tuple(
    f"{c}_applied_mNm" for c in MOMENT_COMPONENTS
)
_SENSED = tuple(f"{c}_sensed_g" for c in FORCE_COMPONENTS) + tuple(
    f"{c}_sensed_mNm" for c in MOMENT_COMPONENTS
)
#: The results.csv columns, in the order the bench writes them (issue 6 contract).
COLUMNS: tuple[str, ...] = ("config", "load_g", *_APPLIED, *_SENSED)

#: Rows whose error is further than this many standard deviations from the mean.
OUTLIER_SIGMA = 3.0


@dataclass(frozen=True)
class ResultRow:
    """One calibration load: applied and sensed wrench (grams-force, mN m; {b1})."""

    config: str
    load_g: float
    applied: tuple[float, float, float, float, float, float]
    sensed: tuple[float, float, float, float, float, float]
    line: int = 0  # line of the CSV file it came from (1 = header), 0 if not from a file

    @property
    def error(self) -> np.ndarray:
        """sensed - applied (6,): [fx fy fz] g, [mx my mz] mN m."""
        return np.subtract(self.sensed, self.applied)


def _cell(value: str | None, line: int, column: str) -> float:
    if value is None or not value.strip():
        raise DataFileError(f"row at line {line}, column {column!r}: empty cell")
    try:
        v = float(value)
    except ValueError:
        raise DataFileError(
            f"row at line {line}, column {column!r}: {value!r} is not a number"
        ) from None
    if not math.isfinite(v):
        raise DataFileError(f"row at line {line}, column {column!r}: {value!r} is not finite")
    return v


def parse_results(text: str, source: str = "results.csv") -> list[ResultRow]:
    """Rows of a results CSV; a missing column or a bad cell names its line and column."""
    reader = csv.DictReader(io.StringIO(text))
    header = reader.fieldnames
    if not header:
        raise DataFileError(f"{source}: empty file (expected the header {','.join(COLUMNS)})")
    names = [h.strip() for h in header]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise DataFileError(
            f"{source}: missing column(s) {', '.join(missing)} in the header (line 1)"
        )
    reader.fieldnames = names
    rows: list[ResultRow] = []
    for record in reader:
        line = reader.line_num
        if None in record:
            raise DataFileError(f"{source}: row at line {line} has more cells than the header")
        config = (record.get("config") or "").strip()
        if not config:
            raise DataFileError(f"{source}: row at line {line}, column 'config': empty cell")
        try:
            load = _cell(record["load_g"], line, "load_g")
            applied = tuple(_cell(record[c], line, c) for c in _APPLIED)
            sensed = tuple(_cell(record[c], line, c) for c in _SENSED)
        except DataFileError as exc:
            raise DataFileError(f"{source}: {exc}") from None
        rows.append(ResultRow(config, load, applied, sensed, line))  # type: ignore[arg-type]
    if not rows:
        raise DataFileError(f"{source}: no data rows after the header")
    return rows


def read_results(path: str | Path) -> list[ResultRow]:
    """Read and parse a results CSV file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise DataFileError(f"cannot read results file {p}: {exc}") from exc
    return parse_results(text, str(p))


def _fmt(v: float) -> str:
    return repr(round(float(v), 6))


def results_csv(rows: Iterable[ResultRow]) -> str:
    """CSV text with exactly :data:`COLUMNS` (values rounded to 1e-6 g / mN m)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([r.config, _fmt(r.load_g), *map(_fmt, r.applied), *map(_fmt, r.sensed)])
    return out.getvalue()


def _nan_none(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def _summary(errors: np.ndarray, unit: str) -> dict[str, Any]:
    e = np.asarray(errors, float).ravel()
    n = e.size
    mean = float(e.mean()) if n else math.nan
    std = float(e.std(ddof=1)) if n > 1 else math.nan
    rms = float(np.sqrt(np.mean(e * e))) if n else math.nan
    mx = float(np.max(np.abs(e))) if n else math.nan
    return {
        f"mean_{unit}": _nan_none(mean),
        f"std_{unit}": _nan_none(std),
        f"rms_{unit}": _nan_none(rms),
        f"max_abs_{unit}": _nan_none(mx),
        "n": n,
    }


def error_stats(rows: Sequence[ResultRow]) -> dict[str, Any]:
    """The Experiment I statistics of ``rows`` as one JSON-ready mapping.

    Keys: ``n_rows``; ``force`` (``mean_g``, ``std_g`` (ddof = 1), ``rms_g``, ``max_abs_g``,
    ``n`` components) and ``moment`` (the same in ``_mNm``) over all components of all rows;
    ``components`` (per fx .. mz), ``configs`` (per configuration label, in order of first
    appearance) and ``outliers`` (one entry per component further than 3 standard
    deviations of its kind from the kind's mean). NaN (a std of one value) is None.
    """
    if not rows:
        raise DataFileError("no result rows to compute statistics from")
    err = np.array([r.error for r in rows])  # (N, 6)
    out: dict[str, Any] = {
        "n_rows": len(rows),
        "force": _summary(err[:, :3], "g"),
        "moment": _summary(err[:, 3:], "mNm"),
    }
    comps: dict[str, Any] = {}
    for j, name in enumerate(FORCE_COMPONENTS + MOMENT_COMPONENTS):
        comps[name] = _summary(err[:, j], "g" if j < 3 else "mNm")
    out["components"] = comps
    configs: dict[str, Any] = {}
    for label in dict.fromkeys(r.config for r in rows):
        sel = np.array([r.config == label for r in rows])
        configs[label] = {
            "n_rows": int(sel.sum()),
            "force": _summary(err[sel, :3], "g"),
            "moment": _summary(err[sel, 3:], "mNm"),
        }
    out["configs"] = configs
    outliers: list[dict[str, Any]] = []
    for kind, cols, unit in (("force", range(3), "g"), ("moment", range(3, 6), "mNm")):
        mean, std = out[kind][f"mean_{unit}"], out[kind][f"std_{unit}"]
        if std is None or std == 0.0:
            continue
        for i, r in enumerate(rows):
            for j in cols:
                dev = (err[i, j] - mean) / std
                if abs(dev) > OUTLIER_SIGMA:
                    outliers.append(
                        {
                            "row": i + 1,
                            "line": r.line,
                            "config": r.config,
                            "load_g": r.load_g,
                            "component": (FORCE_COMPONENTS + MOMENT_COMPONENTS)[j],
                            f"error_{unit}": float(err[i, j]),
                            "sigmas": float(dev),
                        }
                    )
    out["outliers"] = outliers
    return out


def _num(v: float | None, digits: int = 2) -> str:
    return "nan" if v is None else f"{v:.{digits}f}"


def _vec(v: Sequence[float], digits: int = 2) -> str:
    return ", ".join(f"{x:+.{digits}f}" for x in v)


def report_markdown(
    rows: Sequence[ResultRow],
    stats: Mapping[str, Any] | None = None,
    title: str = "Experiment I: calibration weights",
    configs_deg: Mapping[str, Sequence[float]] | None = None,
    notes: Sequence[str] = (),
) -> str:
    """A Markdown report: a Table III style table (applied / sensed per load) + statistics."""
    stats = stats or error_stats(rows)
    lines = [f"# {title}", ""]
    lines += list(notes) + ([""] if notes else [])
    if configs_deg:
        lines += ["| config | psi = [theta_1L, delta_1, ...] (deg) |", "|---|---|"]
        lines += [f"| {k} | {_vec(v, 1)} |" for k, v in configs_deg.items()]
        lines.append("")
    lines += [
        "## Applied and sensed wrench (as the paper's Table III)",
        "",
        "| config | load (g) | f applied (g) | f sensed (g) | m applied (mN m) | m sensed (mN m) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.config} | {r.load_g:g} | {_vec(r.applied[:3])} | {_vec(r.sensed[:3])} | "
            f"{_vec(r.applied[3:])} | {_vec(r.sensed[3:])} |"
        )
    f, m = stats["force"], stats["moment"]
    lines += [
        "",
        "## Error statistics (sensed - applied, all components)",
        "",
        "| | mean | std (ddof 1) | RMS | max abs | n |",
        "|---|---|---|---|---|---|",
        f"| force (g) | {_num(f['mean_g'])} | {_num(f['std_g'])} | {_num(f['rms_g'])} | "
        f"{_num(f['max_abs_g'])} | {f['n']} |",
        f"| moment (mN m) | {_num(m['mean_mNm'])} | {_num(m['std_mNm'])} | "
        f"{_num(m['rms_mNm'])} | {_num(m['max_abs_mNm'])} | {m['n']} |",
        "",
        "The paper (Xu & Simaan 2010, Section VI) reports force mean -0.35 g, std 0.94 g and "
        "moment mean 0.11 mN m, std 1.70 mN m.",
        "",
        "### Per component",
        "",
        "| component | mean | std | RMS | max abs |",
        "|---|---|---|---|---|",
    ]
    for name, s in stats["components"].items():
        u = "g" if name.startswith("f") else "mNm"
        lines.append(
            f"| {name} ({'g' if u == 'g' else 'mN m'}) | {_num(s[f'mean_{u}'])} | "
            f"{_num(s[f'std_{u}'])} | {_num(s[f'rms_{u}'])} | {_num(s[f'max_abs_{u}'])} |"
        )
    lines += [
        "",
        "### Per configuration",
        "",
        "| config | rows | force mean (g) | force std (g) | moment mean (mN m) | "
        "moment std (mN m) |",
        "|---|---|---|---|---|---|",
    ]
    for label, s in stats["configs"].items():
        lines.append(
            f"| {label} | {s['n_rows']} | {_num(s['force']['mean_g'])} | "
            f"{_num(s['force']['std_g'])} | {_num(s['moment']['mean_mNm'])} | "
            f"{_num(s['moment']['std_mNm'])} |"
        )
    lines += ["", "### Outliers (> 3 standard deviations from the mean)", ""]
    if not stats["outliers"]:
        lines.append("None.")
    else:
        lines += [
            "| row | config | load (g) | component | error | sigmas |",
            "|---|---|---|---|---|---|",
        ]
        for o in stats["outliers"]:
            key = "error_g" if "error_g" in o else "error_mNm"
            unit = "g" if key == "error_g" else "mN m"
            lines.append(
                f"| {o['row']} | {o['config']} | {o['load_g']:g} | {o['component']} | "
                f"{o[key]:+.3f} {unit} | {o['sigmas']:+.2f} |"
            )
    return "\n".join(lines) + "\n"


def jsonable(value: Any) -> Any:
    """``json.dump(default=...)`` for the summaries: arrays and numpy scalars as numbers,
    paths as text."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
