"""``continuum-wrench calibrate``: bench data in, ``cal.toml`` and a fit report out.

Bench data come from a bench run's recording (``bench.mcap``: its ``BENCH_STEP`` events
carry each load's window means, a ``DEVICE_INFO`` event (or ``run_params["device_info"]``)
the load-cell board's identity, its
attachments the robot and the calibration the data were taken with) or from a bench output
directory (its ``bench.mcap``). The fit itself is
:func:`continuum_wrench.estimation.calibration.fit_calibration` (regularised toward the
nominal values); this module does the I/O: reading, splitting fitted / held-out
configurations, statistics before and after, the fit's checks (a parameter on a bound, a
held-out error that rose) and the calibration file (:func:`fitted_calibration`, written by
``actuation.units.Calibration.to_toml``)::

    [identity]       robot_digest, board_id, counts_per_n, fitted_utc
    [encoder]        (copied from the calibration the data were taken with)
    [load_cells]     gain_n_per_count, offset_counts (fitted or copied), tare_n
    [kinematics]     kappa, theta_c_deg, correction_shape
    [fit]            what was fitted, values, std, prior std, correlations, held-out stats

The service (``run --calibration``), replay and ``bench run`` read it
(``actuation.units.Calibration.from_toml``) and check its identity
(``Calibration.check_applies``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.actuation.units import (
    Calibration,
    CalibrationIdentity,
    FitRecord,
    HeldOutStats,
    KinematicCorrections,
    LoadCellCalibration,
    TwistStiffnessTable,
    board_name,
)
from continuum_wrench.constants import G0
from continuum_wrench.errors import ConfigError, InputError, LogFormatError
from continuum_wrench.estimation.calibration import (
    DEFAULT_DATA_STD,
    STIFFNESS_GROUPS,
    BenchSample,
    CalibrationFit,
    fit_calibration,
    fitted_model,
    sensed_wrenches,
)
from continuum_wrench.experiments.report import ResultRow, error_stats
from continuum_wrench.progress import Progress

__all__ = [
    "DEVICE_INFO_EVENT",
    "DEVICE_INFO_PARAM",
    "TWIST_GJ_START",
    "BenchData",
    "RecordedBoard",
    "cross_validate",
    "fitted_calibration",
    "load_bench_data",
    "run_calibration",
    "twist_start",
]

#: the ``/events`` code whose text (JSON: board_id, counts_per_n, offset_counts) records
#: what the load-cell board reported of itself after the backend opened
DEVICE_INFO_EVENT = "DEVICE_INFO"
#: the recording's ``run_params`` key that may carry the same (a mapping)
DEVICE_INFO_PARAM = "device_info"


#: the twist fit's start for G J when the data's calibration has no [twist]: a factor of
#: the composite's (tubes') G J, the geometric middle of the disk design's x0.26 .. x5.7
#: (docs/cosserat.md) rounded up: the soft end makes the reduced model's Newton iterations
#: fail to converge at the paper's loads (a twist of 75 deg at x1)
TWIST_GJ_START = 2.0


def twist_start(data: BenchData, pieces: int | None = None) -> Any:
    """The twist fit's start: the data's calibration's [twist], else the design values with
    G J x :data:`TWIST_GJ_START`; for ``pieces`` elements per segment (None: the [twist]
    table's, else 1)."""
    from continuum_wrench.estimation.twist import TwistStiffness, nominal_stiffness

    tw = data.calibration.twist
    if tw is not None:
        return TwistStiffness.of_table(tw, pieces)  # pieces: a refit for another one
    return nominal_stiffness(data.model, pieces=pieces or 1).scaled(gj=TWIST_GJ_START)


@dataclass(frozen=True)
class RecordedBoard:
    """The load-cell board as a recording's ``DEVICE_INFO`` event gives it."""

    board_id: int
    counts_per_n: float
    offset_counts: int = 0


@dataclass(frozen=True)
class BenchData:
    """Bench samples with the robot model, calibration and board they were taken with."""

    samples: tuple[BenchSample, ...]
    model: Any  # estimation.RobotModel (the recorded robot, without calibration corrections)
    calibration: Calibration
    source: str
    device: RecordedBoard | None = None  # None: the recording names no board


def _arr(d: dict[str, Any], key: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise LogFormatError(f"{where}: BENCH_STEP event lacks a numeric {key!r}") from exc
    return a


def _board(text: Any, where: str) -> RecordedBoard:
    try:
        d = json.loads(text)
        board_id, cpn = d["board_id"], d["counts_per_n"]
        off = d.get("offset_counts", 0)
        ok = (
            isinstance(board_id, int)
            and not isinstance(board_id, bool)
            and isinstance(cpn, int | float)
            and math.isfinite(cpn)
            and cpn > 0
            and isinstance(off, int)
        )
    except (TypeError, ValueError, KeyError) as exc:
        raise LogFormatError(f"{where}: a {DEVICE_INFO_EVENT} event is malformed: {exc}") from exc
    if not ok:
        raise LogFormatError(f"{where}: a {DEVICE_INFO_EVENT} event has bad values: {text!r}")
    return RecordedBoard(int(board_id), float(cpn), int(off))


def load_bench_data(path: str | Path) -> BenchData:
    """Read bench data from a bench output directory or its ``bench.mcap``."""
    from continuum_wrench.estimation import RobotModel
    from continuum_wrench.logging import Event, open_recording

    p = Path(path)
    if p.is_dir():
        p = p / "bench.mcap"
    if not p.exists():
        raise InputError(f"no bench recording at {p} (give a bench output directory or MCAP)")
    samples: list[BenchSample] = []
    boards: list[RecordedBoard] = []
    with open_recording(p, require=(Event.topic,)) as rec:
        info = rec.info
        try:
            robot = schema.loads_toml(info.robot_config_toml, f"{p} robot.toml")
            model = RobotModel.from_dict(robot, f"{p} robot.toml")
            calibration = schema.loads_toml(info.calibration_toml, f"{p} calibration.toml")
            cal = Calibration.from_mapping(calibration, model.n_segments)
        except ConfigError as exc:
            raise LogFormatError(f"{p}: recorded robot / calibration: {exc}") from exc
        recorded = (info.run_params or {}).get(DEVICE_INFO_PARAM)
        if recorded is not None:
            boards.append(_board(json.dumps(recorded), f"{p} run_params"))
        for _, _, record in rec.iter(topics=(Event.topic,)):
            if record.get("code") == DEVICE_INFO_EVENT:
                boards.append(_board(record.get("text"), str(p)))
                continue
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
    if len(set(boards)) > 1:
        raise LogFormatError(
            f"{p}: {DEVICE_INFO_EVENT} events name different boards: "
            + ", ".join(f"{board_name(b.board_id)} at {b.counts_per_n:g} counts/N" for b in boards)
        )
    return BenchData(tuple(samples), model, cal, str(p), boards[0] if boards else None)


def _rows(samples: Sequence[BenchSample], sensed: np.ndarray) -> list[ResultRow]:
    def units(w: np.ndarray) -> tuple[float, ...]:
        return tuple((w[:3] / G0 * 1e3).tolist() + (w[3:] * 1e3).tolist())

    return [
        ResultRow(s.config, s.load_g, units(np.asarray(s.applied_wrench)), units(w))  # type: ignore[arg-type]
        for s, w in zip(samples, sensed, strict=True)
    ]


def _stats(
    model: Any, samples: Sequence[BenchSample], gain: Any, offset: Any, stiffness: Any = None
) -> Any:
    if not samples:
        return None
    sensed = sensed_wrenches(model, samples, gain, offset, stiffness=stiffness)
    return error_stats(_rows(samples, sensed))


def _fit_warnings(fit: CalibrationFit, before: Any, after: Any) -> list[str]:
    """The fit's checks: convergence, parameters on a bound, held-out errors that rose."""
    out: list[str] = []
    if not fit.success:
        out.append(f"the fit did not converge: {fit.message}")
    if fit.at_bound:
        out.append(
            f"parameter(s) {', '.join(fit.at_bound)} ended on a bound: the data do not "
            "determine them (fit fewer groups, or a tighter prior)"
        )
    if before is not None and after is not None:
        for kind, unit, label in (("force", "g", "g"), ("moment", "mNm", "mN m")):
            b, a = before[kind][f"std_{unit}"], after[kind][f"std_{unit}"]
            if b is not None and a is not None and a > b:
                out.append(
                    f"the held-out {kind} error std rose from {b:.3f} to {a:.3f} {label}: the "
                    "fit does not generalise (fit fewer groups, more configurations)"
                )
    return out


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _short(stats: Any) -> dict[str, Any]:
    return {"force_std_g": stats["force"]["std_g"], "moment_std_mNm": stats["moment"]["std_mNm"]}


def cross_validate(
    data: BenchData,
    samples: Sequence[BenchSample],
    fit: Sequence[str],
    correction_shape: str,
    prior_std: Mapping[str, float] | None,
    data_std: float,
    progress: Progress | None = None,
    stiffness: Any = None,
) -> dict[str, Any] | None:
    """Leave-one-configuration-out over ``samples``: per configuration, the error std of
    the fit on the others, before (the calibration the data were taken with) and after.
    None with fewer than two configurations. ``progress`` advances by one per refit."""
    configs = list(dict.fromkeys(s.config for s in samples))
    if len(configs) < 2:
        return None
    lc = data.calibration.load_cells
    gain0, off0 = np.array(lc.gain_n_per_count), np.array(lc.offset_counts)
    start = data.calibration.apply_kinematics(data.model)
    out: dict[str, Any] = {}
    for c in configs:
        if progress is not None:
            progress.note(f"cross-validation: {c} left out")
        train = [s for s in samples if s.config != c]
        test = [s for s in samples if s.config == c]
        res = fit_calibration(
            start, train, gain0, off0, fit, correction_shape, prior_std, data_std, stiffness
        )
        if progress is not None:
            progress.advance()
        model = fitted_model(data.model, res)
        after = _stats(model, test, res.gain_n_per_count, res.offset_counts, res.stiffness)
        out[c] = {
            "before": _short(_stats(start, test, gain0, off0, stiffness)),
            "after": _short(after),
        }
    return {"left_out": out}


def run_calibration(
    data: BenchData,
    fit: Sequence[str] = ("kappa", "theta_c", "gain"),
    holdout: Sequence[str] | None = None,
    correction_shape: str = "smooth",
    prior_std: Mapping[str, float] | None = None,
    data_std: float = DEFAULT_DATA_STD,
    now: datetime | None = None,
    cv: bool = False,
    progress: Progress | None = None,
    estimator: str = "paper",
    twist_pieces: int | None = None,
) -> tuple[CalibrationFit, dict[str, Any]]:
    """Fit on the configurations not held out; statistics before / after on both sets.

    ``holdout`` None: the last configuration is held out when there are at least two.
    ``prior_std`` / ``data_std``: see ``fit_calibration``. The summary's ``warnings`` are
    the fit's checks (a parameter on a bound, a held-out error std that rose, no
    convergence); ``notes`` what else a user should know (no board identity recorded);
    ``identity`` what :func:`fitted_calibration` writes to ``[identity]`` (``now``: the
    fit's date, default the current UTC time). ``cv``: also leave each fitted
    configuration out in turn (:func:`cross_validate`, key ``cross_validation``); a
    left-out configuration whose force or moment error std rose is a warning.
    ``progress`` counts the fits (one, and one per left-out configuration with ``cv``).
    ``estimator`` "twist": calibrate the twist estimator (estimation.twist), its stiffness
    groups (ei, gj, compliance) added to ``fit``, from :func:`twist_start`; the summary's
    ``twist`` then gives the fitted stiffness. ``twist_pieces``: the twist estimator's
    elements per segment (None: the data's [twist] table's, else 1; more than 1 runs the
    reference kernel, milliseconds an estimate: docs/estimation.md).
    """
    if estimator not in ("paper", "twist"):
        raise InputError(f"unknown estimator {estimator!r}; choose from paper, twist")
    if twist_pieces is not None and estimator != "twist":
        raise InputError("twist_pieces is the twist estimator's: give estimator='twist'")
    stiffness = twist_start(data, twist_pieces) if estimator == "twist" else None
    if stiffness is not None:
        fit = (*fit, *(g for g in STIFFNESS_GROUPS if g not in fit))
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
    if progress is not None:
        n_cv = len(dict.fromkeys(s.config for s in fit_s)) if cv else 0
        progress.set_total(1 + (n_cv if n_cv >= 2 else 0))
        progress.note("fitting")
    result = fit_calibration(
        before, fit_s, gain0, off0, fit, correction_shape, prior_std, data_std, stiffness
    )
    if progress is not None:
        progress.advance()
    after = fitted_model(data.model, result)
    g1, o1, s1 = result.gain_n_per_count, result.offset_counts, result.stiffness
    stats = {
        "before": {
            "fitted": _stats(before, fit_s, gain0, off0, stiffness),
            "held_out": _stats(before, held_s, gain0, off0, stiffness),
        },
        "after": {
            "fitted": _stats(after, fit_s, g1, o1, s1),
            "held_out": _stats(after, held_s, g1, o1, s1),
        },
    }
    warnings = _fit_warnings(result, stats["before"]["held_out"], stats["after"]["held_out"])
    loco = (
        cross_validate(data, fit_s, fit, correction_shape, prior_std, data_std, progress, stiffness)
        if cv
        else None
    )
    for c, r in (loco or {}).get("left_out", {}).items():
        for key, label in (
            ("force_std_g", "force error std (g)"),
            ("moment_std_mNm", "moment error std (mN m)"),
        ):
            b, a = r["before"][key], r["after"][key]
            if b is not None and a is not None and a > b:
                warnings.append(
                    f"cross-validation: {c} left out, its {label} rose from {b:.3f} to {a:.3f}"
                )
    notes: list[str] = []
    if data.device is None:
        notes.append(
            f"{data.source} names no load-cell board (no {DEVICE_INFO_EVENT} event): the "
            "calibration records none, and applying it cannot check the board"
        )
    when = (now or datetime.now(UTC)).astimezone(UTC).replace(microsecond=0)
    dev = data.device
    summary = {
        "source": data.source,
        "fitted_configs": [c for c in configs if c not in held],
        "held_out_configs": held,
        "fit": list(result.fitted),
        "estimator": estimator,
        "correction_shape": correction_shape,
        "success": result.success,
        "message": result.message,
        "residual_std": result.residual_std,
        "data_std": float(data_std),
        "parameters": {
            n: {"value": float(v), "std": float(s), "prior_std": _finite_or_none(ps)}
            for n, v, s, ps in zip(
                result.names,
                _display(result, result.values),
                _display(result, result.std),
                _display(result, result.prior_std),
                strict=True,
            )
        },
        "correlation": {
            "names": list(result.names),
            "matrix": np.round(result.correlation, 6).tolist(),
        },
        "rank": result.rank,
        "n_parameters": len(result.values),
        "condition": _finite_or_none(result.condition),
        "at_bound": list(result.at_bound),
        **stats,
        "cross_validation": loco,
        "warnings": warnings,
        "notes": notes,
        "twist": None
        if s1 is None
        else {
            "ei_nm2": list(s1.ei_nm2),
            "gj_nm2": list(s1.gj_nm2),
            "compliance_m_n": list(s1.compliance_m_n),
            "std": [float(v) for v in result.stiffness_std],
            "pieces": s1.pieces,
        },
        "identity": {
            "robot_digest": data.model.digest(),
            "board_id": dev.board_id if dev else None,
            "counts_per_n": dev.counts_per_n if dev else None,
            "fitted_utc": when.isoformat().replace("+00:00", "Z"),
        },
    }
    return result, summary


def _display(fit: CalibrationFit, values: Any) -> list[float]:
    """Values for people: theta_c in degrees, the rest as fitted."""
    return [
        math.degrees(v) if n.startswith("theta_c") else float(v)
        for n, v in zip(fit.names, values, strict=True)
    ]


def _held_out_stats(summary: Mapping[str, Any]) -> tuple[HeldOutStats, ...]:
    st = summary["after"]["held_out"]
    if st is None:
        return ()

    def one(name: str, s: Mapping[str, Any]) -> HeldOutStats:
        f, m = s["force"], s["moment"]
        return HeldOutStats(
            name,
            *(math.nan if v is None else float(v) for v in
              (f["std_g"], f["mean_g"], m["std_mNm"], m["mean_mNm"])),
        )  # fmt: skip

    return (*(one(c, st["configs"][c]) for c in summary["held_out_configs"]), one("*", st))


def fitted_calibration(
    base: Calibration, fit: CalibrationFit, summary: Mapping[str, Any]
) -> Calibration:
    """The calibration a fit gives: ``base`` (what the data were taken with) with the
    fitted load cells and kinematics, ``[identity]`` and ``[fit]`` from ``summary``
    (:func:`run_calibration`'s)."""
    lc = base.load_cells
    load_cells = LoadCellCalibration(
        n_channels=lc.n_channels,
        gain_n_per_count=tuple(map(float, fit.gain_n_per_count)),
        offset_counts=tuple(map(float, fit.offset_counts)),
        tare_n=lc.tare_n,
    )
    kin = base.kinematics
    if "kappa" in fit.fitted or "theta_c" in fit.fitted:
        kin = KinematicCorrections(
            tuple(map(float, fit.kappa)), tuple(map(float, fit.theta_c_rad)), fit.correction_shape
        )
    ident = summary["identity"]
    twist = base.twist
    if fit.stiffness is not None:
        st = fit.stiffness
        twist = TwistStiffnessTable(
            tuple(st.ei_nm2),
            tuple(st.gj_nm2),
            tuple(st.compliance_m_n),
            tuple(float(v) for v in fit.stiffness_std),
            st.pieces,
        )
    record = FitRecord(
        groups=tuple(fit.fitted),
        parameters=tuple(fit.names),
        values=tuple(_display(fit, fit.values)),
        std=tuple(_display(fit, fit.std)),
        prior_std=tuple(_display(fit, fit.prior_std)),
        correlation=tuple(tuple(round(float(v), 4) for v in row) for row in fit.correlation),
        fitted_configs=tuple(summary["fitted_configs"]),
        holdout=tuple(summary["held_out_configs"]),
        holdout_stats=_held_out_stats(summary),
        residual_std=float(fit.residual_std),
        rank=int(fit.rank),
        condition=float(fit.condition),
        warnings=tuple(summary["warnings"]),
    )
    return replace(
        base,
        load_cells=load_cells,
        kinematics=kin,
        identity=CalibrationIdentity(
            ident["robot_digest"], ident["fitted_utc"], ident["board_id"], ident["counts_per_n"]
        ),
        fit=record,
        twist=twist,
    )
