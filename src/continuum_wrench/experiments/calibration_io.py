"""``continuum-wrench calibrate``: bench data in, ``cal.toml`` and a fit report out.

Bench data come from a bench run's recording (``bench.mcap``: its ``BENCH_STEP`` events
carry each load's window means, its attachments the robot and the calibration the data
were taken with) or from a bench output directory (its ``bench.mcap``). The fit itself is
:func:`continuum_wrench.estimation.calibration.fit_calibration`; this module does the
I/O: reading, splitting fitted / held-out configurations, statistics before and after,
and writing the calibration file::

    [encoder]        (copied from the calibration the data were taken with)
    [load_cells]     gain_n_per_count, offset_counts (fitted or copied), tare_n
    [kinematics]     kappa, theta_c_deg, correction_shape

with the one-sigma uncertainties as comments. The service (``run --calibration``), replay
and ``bench run`` read it (``actuation.units.Calibration.from_toml``).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.actuation.units import Calibration, KinematicCorrections
from continuum_wrench.constants import G0
from continuum_wrench.errors import ConfigError, InputError, LogFormatError
from continuum_wrench.estimation.calibration import (
    BenchSample,
    CalibrationFit,
    fit_calibration,
    fitted_model,
    sensed_wrenches,
)
from continuum_wrench.experiments.report import ResultRow, error_stats

__all__ = ["BenchData", "calibration_text", "load_bench_data", "run_calibration"]


@dataclass(frozen=True)
class BenchData:
    """Bench samples with the robot model and calibration they were taken with."""

    samples: tuple[BenchSample, ...]
    model: Any  # estimation.RobotModel (the recorded robot, without calibration corrections)
    calibration: Calibration
    source: str


def _arr(d: dict[str, Any], key: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"{where}: BENCH_STEP event lacks a numeric {key!r}") from exc
    return a


def load_bench_data(path: str | Path) -> BenchData:
    """Read bench data from a bench output directory or its ``bench.mcap``."""
    from continuum_wrench.estimation import RobotModel
    from continuum_wrench.logging import open_recording

    p = Path(path)
    if p.is_dir():
        p = p / "bench.mcap"
    if not p.exists():
        raise InputError(f"no bench recording at {p} (give a bench output directory or MCAP)")
    samples: list[BenchSample] = []
    with open_recording(p, require=("/events",)) as rec:
        info = rec.info
        try:
            model = RobotModel.from_dict(tomllib.loads(info.robot_config_toml), f"{p} robot.toml")
            cal = Calibration.from_mapping(tomllib.loads(info.calibration_toml), model.n_segments)
        except (tomllib.TOMLDecodeError, ConfigError) as exc:
            raise LogFormatError(f"{p}: recorded robot / calibration: {exc}") from exc
        for _, _, record in rec.iter(topics=("/events",)):
            if record.get("code") != "BENCH_STEP":
                continue
            try:
                d = json.loads(record["text"])
            except (TypeError, ValueError) as exc:
                raise LogFormatError(f"{p}: a BENCH_STEP event is not JSON: {exc}") from exc
            samples.append(
                BenchSample(
                    str(d.get("config", "")),
                    float(d.get("load_g", 0.0)),
                    _arr(d, "positions_tare_m", str(p)),
                    _arr(d, "counts_tare", str(p)),
                    _arr(d, "positions_load_m", str(p)),
                    _arr(d, "counts_load", str(p)),
                    _arr(d, "applied_wrench", str(p)),
                )
            )
    if not samples:
        raise LogFormatError(f"{p}: no BENCH_STEP events (is this a bench run's recording?)")
    return BenchData(tuple(samples), model, cal, str(p))


def _rows(samples: Sequence[BenchSample], sensed: np.ndarray) -> list[ResultRow]:
    def units(w: np.ndarray) -> tuple[float, ...]:
        return tuple((w[:3] / G0 * 1e3).tolist() + (w[3:] * 1e3).tolist())

    return [
        ResultRow(s.config, s.load_g, units(np.asarray(s.applied_wrench)), units(w))  # type: ignore[arg-type]
        for s, w in zip(samples, sensed, strict=True)
    ]


def _stats(model: Any, samples: Sequence[BenchSample], gain: Any, offset: Any) -> Any:
    if not samples:
        return None
    return error_stats(_rows(samples, sensed_wrenches(model, samples, gain, offset)))


def run_calibration(
    data: BenchData,
    fit: Sequence[str] = ("kappa", "theta_c", "gain"),
    holdout: Sequence[str] | None = None,
    correction_shape: str = "smooth",
) -> tuple[CalibrationFit, dict[str, Any]]:
    """Fit on the configurations not held out; statistics before / after on both sets.

    ``holdout`` None: the last configuration is held out when there are at least two.
    """
    configs = list(dict.fromkeys(s.config for s in data.samples))
    if holdout is None:
        held = configs[-1:] if len(configs) >= 2 else []
    else:
        held = list(holdout)
        unknown = [h for h in held if h not in configs]
        if unknown:
            raise InputError(
                f"held-out configuration(s) {unknown} not in the data ({', '.join(configs)})"
            )
    fit_s = [s for s in data.samples if s.config not in held]
    held_s = [s for s in data.samples if s.config in held]
    if not fit_s:
        raise InputError("every configuration is held out: nothing left to fit")
    lc = data.calibration.load_cells
    gain0, off0 = np.array(lc.gain_n_per_count), np.array(lc.offset_counts)
    before = data.calibration.apply_kinematics(data.model)
    result = fit_calibration(before, fit_s, gain0, off0, fit, correction_shape)
    after = fitted_model(data.model, result)
    summary = {
        "source": data.source,
        "fitted_configs": [c for c in configs if c not in held],
        "held_out_configs": held,
        "fit": list(result.fitted),
        "correction_shape": correction_shape,
        "success": result.success,
        "message": result.message,
        "residual_std": result.residual_std,
        "parameters": {
            n: {"value": float(v), "std": float(s)}
            for n, v, s in zip(result.names, _display(result), _display_std(result), strict=True)
        },
        "before": {
            "fitted": _stats(before, fit_s, gain0, off0),
            "held_out": _stats(before, held_s, gain0, off0),
        },
        "after": {
            "fitted": _stats(after, fit_s, result.gain_n_per_count, result.offset_counts),
            "held_out": _stats(after, held_s, result.gain_n_per_count, result.offset_counts),
        },
    }
    return result, summary


def _display(fit: CalibrationFit) -> list[float]:
    """Values for people: theta_c in degrees, the rest as fitted."""
    return [
        math.degrees(v) if n.startswith("theta_c") else float(v)
        for n, v in zip(fit.names, fit.values, strict=True)
    ]


def _display_std(fit: CalibrationFit) -> list[float]:
    return [
        math.degrees(s) if n.startswith("theta_c") else float(s)
        for n, s in zip(fit.names, fit.std, strict=True)
    ]


def _toml_list(values: Any) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def calibration_text(base: Calibration, fit: CalibrationFit, note: str = "") -> str:
    """The ``cal.toml`` text for a fit (uncertainties as comments)."""
    e, lc = base.encoder, base.load_cells
    std = dict(zip(fit.names, fit.std, strict=True))

    def sd(prefix: str, count: int, deg: bool = False) -> str:
        vals = [std.get(f"{prefix}_{i + 1}") for i in range(count)]
        if all(v is None for v in vals):
            return "not fitted"
        conv = [math.degrees(v) if deg else v for v in vals if v is not None]
        return "1-sigma " + ", ".join(f"{v:.3g}" for v in conv)

    n = len(fit.kappa)
    kin_fitted = "kappa" in fit.fitted or "theta_c" in fit.fitted
    lines = [
        "# Calibration fitted by `continuum-wrench calibrate` (Xu & Simaan 2010, eqs. 25-26)",
        *(f"# {line}" for line in note.splitlines() if line),
        "",
        "[encoder]",
        f"pitch_m = {float(e.pitch_m)!r}",
        f"gear_ratio = {float(e.gear_ratio)!r}",
        f"counts_per_rev = {float(e.counts_per_rev)!r}",
        f"zero_counts = [{', '.join(str(int(z)) for z in e.zero_counts)}]",
        "",
        "[load_cells]",
        f"# gain: {sd('gain', len(fit.gain_n_per_count))}",
        f"gain_n_per_count = {_toml_list(fit.gain_n_per_count)}",
        f"# offset: {sd('offset', len(fit.offset_counts))}",
        f"offset_counts = {_toml_list(fit.offset_counts)}",
        f"tare_n = {_toml_list(lc.tare_n)}",
        "",
    ]
    kin = base.kinematics
    if kin_fitted or kin is not None:
        kappa = fit.kappa if kin_fitted else kin.kappa  # type: ignore[union-attr]
        theta = fit.theta_c_rad if kin_fitted else kin.theta_c_rad  # type: ignore[union-attr]
        shape = fit.correction_shape if kin_fitted else kin.correction_shape  # type: ignore[union-attr]
        KinematicCorrections(tuple(map(float, kappa)), tuple(map(float, theta)), shape)
        lines += [
            "[kinematics]",
            f"# kappa: {sd('kappa', n)}",
            f"kappa = {_toml_list(kappa)}",
            f"# theta_c: {sd('theta_c', n, deg=True)} deg",
            f"theta_c_deg = {_toml_list([math.degrees(t) for t in theta])}",
            f'correction_shape = "{shape}"',
            "",
        ]
    return "\n".join(lines)
