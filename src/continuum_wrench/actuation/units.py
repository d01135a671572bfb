"""Unit conversion at the hardware edge, in one place.

- Encoder counts <-> metres of backbone displacement through a lead screw:
  ``length_m = (counts - zero_counts) * pitch_m / (counts_per_rev * gear_ratio)``
  (``gear_ratio`` = motor revolutions per lead-screw revolution).
- 12-bit ADC counts <-> newtons per load cell:
  ``force_n = (counts - offset_counts) * gain_n_per_count - tare_n``.
  Forces are positive in compression (push), as tau in MODEL.md.

The calibration comes from a TOML file (schema: :meth:`Calibration.from_toml`), unknown
keys rejected by name; defaults describe the reference rig. An optional ``[kinematics]``
table carries fitted kinematic corrections (kappa_t, theta_tc of eqs. 25-26) so that one
file holds everything ``continuum-wrench calibrate`` fits; the service and replay apply
them to the estimator's robot model (:meth:`Calibration.apply_kinematics`).

:class:`Calibration` owns the file both ways (:meth:`Calibration.from_toml`,
:meth:`Calibration.to_toml`, :meth:`Calibration.save`). A fitted file also carries an
``[identity]`` table (the robot model's digest, the load-cell board's ID and counts per
newton, the fit's UTC date) and a ``[fit]`` table (what was fitted, uncertainties,
correlations, held-out statistics); :meth:`Calibration.check_applies` refuses to apply it to
another robot or board (:class:`~continuum_wrench.errors.CalibrationMismatchError`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from continuum_wrench import schema
from continuum_wrench.actuation.messages import (
    ADC_MAX,
    CHANNELS_PER_SEGMENT,
    POSITION_MAX_COUNTS,
    POSITION_MIN_COUNTS,
)
from continuum_wrench.constants import TWIST_MAX_PIECES
from continuum_wrench.errors import (
    BadValueError,
    CalibrationMismatchError,
    ConfigError,
    InputError,
    MissingKeyError,
    NonFiniteError,
    OutOfRangeError,
    ShapeError,
    UnknownKeyError,
)

__all__ = [
    "BoardIdentity",
    "Calibration",
    "CalibrationIdentity",
    "EncoderScale",
    "FitRecord",
    "HeldOutStats",
    "KinematicCorrections",
    "LoadCellCalibration",
    "TwistStiffnessTable",
]


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise NonFiniteError(f"{name} must be finite, got {value!r}")
    return v


def _per_channel(name: str, value: float | Sequence[float], n: int) -> tuple[float, ...]:
    if isinstance(value, int | float):
        return (_finite(name, value),) * n
    vals = tuple(_finite(f"{name}[{k}]", v) for k, v in enumerate(value))
    if len(vals) != n:
        raise ShapeError(f"{name} has {len(vals)} values for {n} channels")
    return vals


@dataclass(frozen=True)
class EncoderScale:
    """Lead-screw actuators: encoder counts <-> backbone displacement in metres."""

    n_channels: int = 9
    pitch_m: float = 0.5e-3
    gear_ratio: float = 1.0
    counts_per_rev: float = 4096.0
    zero_counts: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.n_channels <= 0 or self.n_channels % CHANNELS_PER_SEGMENT:
            raise ShapeError(f"n_channels = {self.n_channels} is not 3*n")
        for name in ("pitch_m", "gear_ratio", "counts_per_rev"):
            if _finite(name, getattr(self, name)) <= 0:
                raise OutOfRangeError(f"{name} must be positive, got {getattr(self, name)}")
        zero = self.zero_counts or (0,) * self.n_channels
        if len(zero) != self.n_channels:
            raise ShapeError(f"zero_counts has {len(zero)} values for {self.n_channels}")
        object.__setattr__(self, "zero_counts", tuple(int(z) for z in zero))
        object.__setattr__(self, "_zero", np.array(self.zero_counts, dtype=np.int64))

    @property
    def counts_per_m(self) -> float:
        """Encoder counts per metre of backbone displacement."""
        return self.counts_per_rev * self.gear_ratio / self.pitch_m

    @property
    def range_m(self) -> tuple[float, float]:
        """Displacements representable on the wire (signed 20-bit counts), zero at 0."""
        return POSITION_MIN_COUNTS / self.counts_per_m, POSITION_MAX_COUNTS / self.counts_per_m

    def to_m(self, counts: Sequence[int] | np.ndarray) -> np.ndarray:
        """Encoder counts -> displacement in metres."""
        c = np.asarray(counts, dtype=np.int64)
        return (c - self._zero) / self.counts_per_m  # type: ignore[attr-defined]

    def to_counts(self, length_m: Sequence[float] | np.ndarray) -> tuple[int, ...]:
        """Displacement in metres -> nearest encoder counts (range-checked)."""
        x = np.asarray(length_m, dtype=float)
        if x.shape != (self.n_channels,):
            raise ShapeError(f"expected {self.n_channels} positions, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise NonFiniteError(f"non-finite position in {x.tolist()}")
        c = np.rint(x * self.counts_per_m).astype(np.int64) + self._zero  # type: ignore[attr-defined]
        bad = (c < POSITION_MIN_COUNTS) | (c > POSITION_MAX_COUNTS)
        if bad.any():
            k = int(np.argmax(bad))
            raise OutOfRangeError(
                f"actuator {k}: {x[k]:.6g} m = {int(c[k])} counts is outside the 20-bit "
                f"position range [{POSITION_MIN_COUNTS}, {POSITION_MAX_COUNTS}]"
            )
        return tuple(int(v) for v in c)


@dataclass(frozen=True)
class LoadCellCalibration:
    """Per-channel ADC gain and offset, and the tare taken on the host."""

    n_channels: int = 9
    gain_n_per_count: tuple[float, ...] = ()
    offset_counts: tuple[float, ...] = ()
    tare_n: tuple[float, ...] = ()
    _gain: np.ndarray = field(init=False, repr=False, compare=False)
    _offset: np.ndarray = field(init=False, repr=False, compare=False)
    _tare: np.ndarray = field(init=False, repr=False, compare=False)

    #: Nominal board: 0 N at mid-scale, 200 counts per newton (about +-10 N full scale).
    NOMINAL_GAIN_N_PER_COUNT = 1.0 / 200.0
    NOMINAL_OFFSET_COUNTS = 2048.0

    def __post_init__(self) -> None:
        n = self.n_channels
        if n <= 0 or n % CHANNELS_PER_SEGMENT:
            raise ShapeError(f"n_channels = {n} is not 3*n")
        gain = _per_channel(
            "gain_n_per_count", self.gain_n_per_count or self.NOMINAL_GAIN_N_PER_COUNT, n
        )
        if any(g == 0 for g in gain):
            raise OutOfRangeError("gain_n_per_count must be non-zero")
        offset = _per_channel("offset_counts", self.offset_counts or self.NOMINAL_OFFSET_COUNTS, n)
        tare = _per_channel("tare_n", self.tare_n or 0.0, n)
        object.__setattr__(self, "gain_n_per_count", gain)
        object.__setattr__(self, "offset_counts", offset)
        object.__setattr__(self, "tare_n", tare)
        object.__setattr__(self, "_gain", np.array(gain))
        object.__setattr__(self, "_offset", np.array(offset))
        object.__setattr__(self, "_tare", np.array(tare))

    def to_n(self, counts: Sequence[int] | np.ndarray) -> np.ndarray:
        """ADC counts -> force in newtons (tare removed)."""
        return (np.asarray(counts, dtype=float) - self._offset) * self._gain - self._tare

    def to_counts(self, force_n: Sequence[float] | np.ndarray) -> np.ndarray:
        """Force in newtons -> the (unrounded, unclipped) ADC counts that would read it."""
        return (np.asarray(force_n, dtype=float) + self._tare) / self._gain + self._offset

    @property
    def range_n(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-channel force at counts 0 and at counts 4095 (lower, upper; tare removed)."""
        a, b = self.to_n(np.zeros(self.n_channels)), self.to_n(np.full(self.n_channels, ADC_MAX))
        return np.minimum(a, b), np.maximum(a, b)

    def tared(
        self,
        mean_counts: Sequence[float] | np.ndarray,
        expected_n: Sequence[float] | np.ndarray | None = None,
    ) -> LoadCellCalibration:
        """A copy whose tare makes ``mean_counts`` (a mean at no external load) read
        ``expected_n`` (default 0 N; a tare in a bent pose expects the forces that hold the
        pose, eq. 13 with no wrench)."""
        raw = (np.asarray(mean_counts, dtype=float) - self._offset) * self._gain
        if raw.shape != (self.n_channels,) or not np.all(np.isfinite(raw)):
            raise ShapeError(f"tare needs {self.n_channels} finite means, got {raw.tolist()}")
        if expected_n is not None:
            want = np.asarray(expected_n, dtype=float)
            if want.shape != raw.shape or not np.all(np.isfinite(want)):
                raise ShapeError(
                    f"tare needs {self.n_channels} finite expected forces, got {want.tolist()}"
                )
            raw = raw - want
        return replace(self, tare_n=tuple(float(v) for v in raw))


@dataclass(frozen=True)
class KinematicCorrections:
    """Per-segment kappa_t and theta_tc (eqs. 25-26, MODEL.md reading) and their shape.

    Pure data here (actuation knows nothing of the estimator); :meth:`apply` hands them to
    a robot model's ``with_corrections``.
    """

    kappa: tuple[float, ...]
    theta_c_rad: tuple[float, ...]
    correction_shape: str = "dead_band"

    def __post_init__(self) -> None:
        if len(self.kappa) != len(self.theta_c_rad) or not self.kappa:
            raise ShapeError(
                f"kinematics: {len(self.kappa)} kappa and {len(self.theta_c_rad)} theta_c "
                "values; give one of each per segment"
            )
        for i, (k, tc) in enumerate(zip(self.kappa, self.theta_c_rad, strict=True)):
            if not (math.isfinite(k) and 0.5 <= k <= 2.0):
                raise BadValueError(f"[kinematics] kappa[{i}] = {k!r} is outside [0.5, 2]")
            if not (math.isfinite(tc) and abs(tc) <= math.radians(45.0)):
                raise BadValueError(
                    f"[kinematics] theta_c_deg[{i}] = {math.degrees(tc)!r} is outside [-45, 45]"
                )
        if self.correction_shape not in ("dead_band", "smooth"):
            raise BadValueError(
                "[kinematics] correction_shape must be 'dead_band' or 'smooth', got "
                f"{self.correction_shape!r}"
            )

    def apply(self, model: Any) -> Any:
        """A corrected copy of ``model`` (an ``estimation.RobotModel``)."""
        if model.n_segments != len(self.kappa):
            raise ShapeError(
                f"[kinematics] has corrections for {len(self.kappa)} segments, the robot "
                f"has {model.n_segments}"
            )
        corrected = model.with_corrections(self.kappa, self.theta_c_rad)
        return replace(corrected, correction_shape=self.correction_shape)


class BoardIdentity(Protocol):
    """What a board reports of itself (``actuation.messages.DeviceInfo`` has these)."""

    @property
    def board_id(self) -> int: ...

    @property
    def counts_per_n(self) -> float: ...


def board_name(board_id: int) -> str:
    """A board ID as people read it: ``0x5A1B``."""
    return f"0x{int(board_id):04X}"


#: relative tolerance on counts per newton when a board is compared with a calibration
#: (the wire may carry it in single precision)
COUNTS_PER_N_RTOL = 1e-6


@dataclass(frozen=True)
class CalibrationIdentity:
    """The ``[identity]`` table: what a calibration was fitted for, and when.

    ``robot_digest``: ``RobotModel.digest()`` of the robot model; ``board_id`` and
    ``counts_per_n``: the load-cell board as it reported itself (None: not known when the
    fit was made); ``fitted_utc``: ISO 8601 UTC date of the fit.
    """

    robot_digest: str
    fitted_utc: str
    board_id: int | None = None
    counts_per_n: float | None = None

    def __post_init__(self) -> None:
        d = self.robot_digest
        if not (isinstance(d, str) and d and all(c in "0123456789abcdef" for c in d)):
            raise BadValueError(
                f"calibration [identity] robot_digest must be lower-case hex, got {d!r}"
            )
        if not isinstance(self.fitted_utc, str) or not self.fitted_utc:
            raise BadValueError(
                f"calibration [identity] fitted_utc must be an ISO 8601 date, got "
                f"{self.fitted_utc!r}"
            )
        if (self.board_id is None) != (self.counts_per_n is None):
            raise MissingKeyError(
                "calibration [identity] needs both board_id and counts_per_n, or neither"
            )
        if self.board_id is not None and (
            isinstance(self.board_id, bool)
            or not isinstance(self.board_id, int)
            or not 0 <= self.board_id < 2**32
        ):
            raise BadValueError(
                f"calibration [identity] board_id must be an integer in [0, 2^32), got "
                f"{self.board_id!r}"
            )
        if self.counts_per_n is not None:
            c = self.counts_per_n
            if isinstance(c, bool) or not isinstance(c, int | float):
                raise BadValueError(
                    f"calibration [identity] counts_per_n must be a number, got {c!r}"
                )
            if not (math.isfinite(_as_float(c)) and 0.0 < c <= 1e6):
                raise BadValueError(
                    f"calibration [identity] counts_per_n = {c!r} is outside (0, 1e+06]"
                )
            object.__setattr__(self, "counts_per_n", float(c))

    def board_text(self) -> str:
        """``board 0x5A1B at 100 counts/N`` (or that no board was recorded)."""
        if self.board_id is None or self.counts_per_n is None:
            return "no recorded board"
        return f"board {board_name(self.board_id)} at {self.counts_per_n:g} counts/N"


@dataclass(frozen=True)
class HeldOutStats:
    """Error statistics (sensed - applied) of one held-out configuration after the fit, or
    of all of them (``config`` = ``"*"``): mean and std over the force components in grams,
    over the moment components in mN m."""

    config: str
    force_std_g: float
    force_mean_g: float
    moment_std_mNm: float
    moment_mean_mNm: float


@dataclass(frozen=True)
class FitRecord:
    """The ``[fit]`` table: how the calibration was fitted (a record; nothing reads it back
    into the conversions).

    ``parameters``/``values``/``std``/``prior_std`` align (theta_c in degrees, gains in
    N/count, offsets in counts; prior_std 0: no prior); ``correlation`` is their correlation
    matrix; ``holdout`` the configurations kept out of the fit and ``holdout_stats`` one entry
    per held-out configuration plus ``"*"`` for all of them; ``warnings`` what the fit's
    checks found.
    """

    groups: tuple[str, ...]
    parameters: tuple[str, ...] = ()
    values: tuple[float, ...] = ()
    std: tuple[float, ...] = ()
    prior_std: tuple[float, ...] = ()
    correlation: tuple[tuple[float, ...], ...] = ()
    fitted_configs: tuple[str, ...] = ()
    holdout: tuple[str, ...] = ()
    holdout_stats: tuple[HeldOutStats, ...] = ()
    residual_std: float = math.nan
    rank: int = 0
    condition: float = math.nan
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        p = len(self.parameters)
        for name in ("values", "std", "prior_std"):
            if len(getattr(self, name)) != p:
                raise ShapeError(
                    f"calibration [fit] {name} has {len(getattr(self, name))} values for "
                    f"{p} parameters"
                )
        if self.correlation and (
            len(self.correlation) != p or any(len(r) != p for r in self.correlation)
        ):
            raise ShapeError(f"calibration [fit] correlation must be {p} x {p}")

    def held_out(self, config: str = "*") -> HeldOutStats | None:
        """The statistics of one held-out configuration (``"*"``: all), if any."""
        return next((h for h in self.holdout_stats if h.config == config), None)


def _kinematics(table: Any, n_segments: int) -> KinematicCorrections:
    if not isinstance(table, Mapping):
        raise BadValueError("[kinematics] must be a table")
    bad = set(table) - {"kappa", "theta_c_deg", "correction_shape"}
    if bad:
        raise UnknownKeyError(
            f"unknown key(s) in [kinematics]: {sorted(bad)} (known: kappa, theta_c_deg, "
            "correction_shape; angles in degrees)"
        )
    out = []
    for key in ("kappa", "theta_c_deg"):
        v = table.get(key)
        if v is None:
            raise MissingKeyError(f"missing key {key!r} in [kinematics]")
        vals = [v] * n_segments if isinstance(v, int | float) and not isinstance(v, bool) else v
        if not isinstance(vals, list) or len(vals) != n_segments:
            raise BadValueError(
                f"[kinematics] {key} must be a number or a list of {n_segments} numbers, got {v!r}"
            )
        for i, x in enumerate(vals):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise BadValueError(f"[kinematics] {key}[{i}] must be a number, got {x!r}")
            if not math.isfinite(_as_float(x)):
                raise BadValueError(f"[kinematics] {key}[{i}] must be finite, got {x!r}")
        out.append(tuple(float(x) for x in vals))
    shape = table.get("correction_shape", "dead_band")
    if not isinstance(shape, str):
        raise BadValueError(f"[kinematics] correction_shape must be a string, got {shape!r}")
    return KinematicCorrections(out[0], tuple(math.radians(x) for x in out[1]), shape)


_ENCODER_KEYS = {"pitch_m", "gear_ratio", "counts_per_rev", "zero_counts"}
_LOAD_KEYS = {"gain_n_per_count", "offset_counts", "tare_n"}
#: plausible ranges (lo exclusive) of the [encoder] numbers
_ENCODER_RANGES = {"pitch_m": (0.0, 1.0), "gear_ratio": (0.0, 1e4), "counts_per_rev": (0.0, 1e9)}
#: plausible ranges of the [load_cells] values, per channel
_LOAD_RANGES = {
    "gain_n_per_count": (-1e3, 1e3),
    "offset_counts": (-1e6, 1e6),
    "tare_n": (-1e4, 1e4),
}


def _as_float(v: float) -> float:
    """float(v); an integer too large for a float is infinite (then refused as such)."""
    try:
        return float(v)
    except OverflowError:
        return math.inf


def _number(section: str, key: str, v: Any, lo: float, hi: float) -> float:
    """A finite number in (lo, hi] for ``[section] key``; the message names both."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise BadValueError(f"calibration [{section}] {key} must be a number, got {v!r}")
    x = _as_float(v)
    if not (math.isfinite(x) and lo < x <= hi):
        raise BadValueError(f"calibration [{section}] {key} = {v!r} is outside ({lo:g}, {hi:g}]")
    return x


def _numbers(
    section: str,
    key: str,
    v: Any,
    n: int,
    lo: float,
    hi: float,
    *,
    integer: bool = False,
    scalar: bool = True,
) -> tuple[float, ...]:
    """A number (``scalar``: the same for every channel) or a list of ``n``, each finite
    and in [lo, hi]; a wrong type, length or value names the key and the index."""
    kind = "an integer" if integer else "a number"
    if scalar and not isinstance(v, list):
        values, name = [v], key
    elif isinstance(v, list):
        if len(v) != n:
            raise BadValueError(
                f"calibration [{section}] {key} has {len(v)} values for {n} channels"
            )
        values, name = v, None
    else:
        raise BadValueError(
            f"calibration [{section}] {key} must be a list of {n} numbers, got {v!r}"
        )
    out = []
    for i, x in enumerate(values):
        where = name or f"{key}[{i}]"
        ok_type = isinstance(x, int) if integer else isinstance(x, int | float)
        if isinstance(x, bool) or not ok_type:
            raise BadValueError(f"calibration [{section}] {where} must be {kind}, got {x!r}")
        f = _as_float(x)
        if not (math.isfinite(f) and lo <= f <= hi):
            raise BadValueError(
                f"calibration [{section}] {where} = {x!r} is outside [{lo:g}, {hi:g}]"
            )
        out.append(f)
    return tuple(out) * n if name is not None else tuple(out)


@dataclass(frozen=True)
class TwistStiffnessTable:
    """``[twist]``: the twist estimator's per-segment stiffness (``estimation.twist``), SI.

    ``std`` is the relative (log) one-sigma uncertainty of ei_1..n, gj_1..n,
    compliance_1..n (what the estimate's model bound uses); empty when not given.
    ``pieces``: the elements per segment the stiffness was fitted for (the estimator built
    from the file takes the same; absent in the file: 1).
    """

    ei_nm2: tuple[float, ...]
    gj_nm2: tuple[float, ...]
    compliance_m_n: tuple[float, ...]
    std: tuple[float, ...] = ()
    pieces: int = 1


_TWIST_KEYS = {"ei_nm2", "gj_nm2", "compliance_m_n", "std", "pieces"}


def _twist(table: Any, n_segments: int) -> TwistStiffnessTable:
    if not isinstance(table, Mapping):
        raise BadValueError("[twist] must be a table")
    bad = set(table) - _TWIST_KEYS
    if bad:
        raise UnknownKeyError(
            f"unknown key(s) in [twist]: {sorted(bad)} (known: {sorted(_TWIST_KEYS)})"
        )
    vals = []
    for key, lo in (("ei_nm2", 1e-12), ("gj_nm2", 1e-12), ("compliance_m_n", 0.0)):
        if key not in table:
            raise MissingKeyError(f"missing key {key!r} in [twist]")
        vals.append(_numbers("twist", key, table[key], n_segments, lo, 1e6, scalar=False))
    std = ()
    if "std" in table:
        std = _numbers("twist", "std", table["std"], 3 * n_segments, 0.0, 10.0, scalar=False)
    pieces = table.get("pieces", 1)
    if (
        isinstance(pieces, bool)
        or not isinstance(pieces, int)
        or not 1 <= pieces <= TWIST_MAX_PIECES
    ):
        raise BadValueError(
            f"calibration [twist] pieces = {pieces!r} must be an integer in 1..{TWIST_MAX_PIECES}"
        )
    return TwistStiffnessTable(*vals, std, pieces)


_IDENTITY_KEYS = {"robot_digest", "board_id", "counts_per_n", "fitted_utc"}
_FIT_KEYS = {
    "groups",
    "parameters",
    "values",
    "std",
    "prior_std",
    "correlation",
    "fitted_configs",
    "holdout",
    "holdout_stats",
    "residual_std",
    "rank",
    "condition",
    "warnings",
}
_STATS_KEYS = ("config", "force_std_g", "force_mean_g", "moment_std_mNm", "moment_mean_mNm")


def _section(table: Any, name: str, known: set[str]) -> Mapping[str, Any]:
    """A calibration ``[name]`` table whose keys are all in ``known`` (typed errors)."""
    if not isinstance(table, Mapping):
        raise BadValueError(f"calibration [{name}] must be a table, got {table!r}")
    bad = set(table) - known
    if bad:
        raise UnknownKeyError(f"unknown key(s) in [{name}]: {sorted(bad)} (known: {sorted(known)})")
    return table


def _identity(table: Any) -> CalibrationIdentity:
    table = _section(table, "identity", _IDENTITY_KEYS)
    for key in ("robot_digest", "fitted_utc"):
        if key not in table:
            raise MissingKeyError(f"missing key {key!r} in calibration [identity]")
    return CalibrationIdentity(
        table["robot_digest"],
        table["fitted_utc"],
        table.get("board_id"),
        table.get("counts_per_n"),
    )


def _strings(where: str, v: Any) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise BadValueError(f"calibration {where} must be a list of strings, got {v!r}")
    return tuple(v)


def _floats(where: str, v: Any) -> tuple[float, ...]:
    """Numbers (nan / inf allowed: an unidentified parameter's std)."""
    if not isinstance(v, list):
        raise BadValueError(f"calibration {where} must be a list of numbers, got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise BadValueError(f"calibration {where}[{i}] must be a number, got {x!r}")
        out.append(_as_float(x))
    return tuple(out)


def _scalar(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise BadValueError(f"calibration {where} must be a number, got {v!r}")
    return _as_float(v)


def _fit(table: Any) -> FitRecord:
    table = _section(table, "fit", _FIT_KEYS)
    if "groups" not in table:
        raise MissingKeyError("missing key 'groups' in calibration [fit]")
    kw: dict[str, Any] = {"groups": _strings("[fit] groups", table["groups"])}
    for key in ("parameters", "fitted_configs", "holdout", "warnings"):
        if key in table:
            kw[key] = _strings(f"[fit] {key}", table[key])
    for key in ("values", "std", "prior_std"):
        if key in table:
            kw[key] = _floats(f"[fit] {key}", table[key])
    if "correlation" in table:
        rows = table["correlation"]
        if not isinstance(rows, list):
            raise BadValueError(
                f"calibration [fit] correlation must be a list of rows, got {rows!r}"
            )
        kw["correlation"] = tuple(_floats(f"[fit] correlation[{i}]", r) for i, r in enumerate(rows))
    for key in ("residual_std", "condition"):
        if key in table:
            kw[key] = _scalar(f"[fit] {key}", table[key])
    if "rank" in table:
        r = table["rank"]
        if isinstance(r, bool) or not isinstance(r, int) or r < 0:
            raise BadValueError(f"calibration [fit] rank must be a whole number, got {r!r}")
        kw["rank"] = r
    if "holdout_stats" in table:
        entries = table["holdout_stats"]
        if not isinstance(entries, list):
            raise BadValueError("calibration [[fit.holdout_stats]] must be an array of tables")
        stats = []
        for i, e in enumerate(entries):
            where = f"[[fit.holdout_stats]] #{i + 1}"
            if not isinstance(e, Mapping):
                raise BadValueError(f"calibration {where} must be a table, got {e!r}")
            extra = set(e) - set(_STATS_KEYS)
            if extra:
                raise UnknownKeyError(f"unknown key(s) in calibration {where}: {sorted(extra)}")
            missing = [k for k in _STATS_KEYS if k not in e]
            if missing:
                raise MissingKeyError(f"missing key(s) {missing} in calibration {where}")
            if not isinstance(e["config"], str):
                raise BadValueError(f"calibration {where} config must be a string")
            stats.append(
                HeldOutStats(e["config"], *(_scalar(f"{where} {k}", e[k]) for k in _STATS_KEYS[1:]))
            )
        kw["holdout_stats"] = tuple(stats)
    try:
        return FitRecord(**kw)
    except ShapeError as exc:
        raise BadValueError(str(exc)) from exc


def _toml_str(v: str) -> str:
    return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_floats(values: Sequence[float]) -> str:
    return "[" + ", ".join(_toml_float(v) for v in values) + "]"


def _toml_float(v: float) -> str:
    x = float(v)
    return "nan" if math.isnan(x) else repr(x)  # repr: bit-exact, 'inf' / '-inf' are TOML


def _toml_strings(values: Sequence[str]) -> str:
    return "[" + ", ".join(_toml_str(v) for v in values) + "]"


@dataclass(frozen=True)
class Calibration:
    """Everything needed to turn wire counts into SI and back, for one rig."""

    encoder: EncoderScale = field(default_factory=EncoderScale)
    load_cells: LoadCellCalibration = field(default_factory=LoadCellCalibration)
    kinematics: KinematicCorrections | None = None
    identity: CalibrationIdentity | None = None
    fit: FitRecord | None = None
    #: the twist estimator's fitted stiffness (``calibrate --estimator twist``), or None
    twist: TwistStiffnessTable | None = None

    def __post_init__(self) -> None:
        if self.encoder.n_channels != self.load_cells.n_channels:
            raise ShapeError(
                f"encoder has {self.encoder.n_channels} channels, load cells "
                f"{self.load_cells.n_channels}"
            )

    @property
    def n_channels(self) -> int:
        return self.encoder.n_channels

    def apply_kinematics(self, model: Any) -> Any:
        """``model`` with this file's ``[kinematics]`` corrections, or unchanged without."""
        return model if self.kinematics is None else self.kinematics.apply(model)

    @classmethod
    def default(cls, n_segments: int = 3) -> Calibration:
        """Nominal calibration of the reference rig with ``n_segments`` segments."""
        n = CHANNELS_PER_SEGMENT * n_segments
        return cls(EncoderScale(n_channels=n), LoadCellCalibration(n_channels=n))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], n_segments: int = 3) -> Calibration:
        """Build from parsed TOML::

        [encoder]      pitch_m, gear_ratio, counts_per_rev, zero_counts (list)
        [load_cells]   gain_n_per_count, offset_counts, tare_n (number or list of 3n)
        [kinematics]   kappa, theta_c_deg (number or list of n), correction_shape
                       ("dead_band" or "smooth"; optional, default dead_band)
        [identity]     robot_digest, fitted_utc, board_id, counts_per_n (the last two
                       together or not at all; the whole table optional)
        [fit]          groups, parameters, values, std, prior_std, correlation,
                       fitted_configs, holdout, [[fit.holdout_stats]], residual_std, rank,
                       condition, warnings (a record of the fit; optional)
        [twist]        ei_nm2, gj_nm2, compliance_m_n (lists of n), std (list of 3n,
                       relative), pieces (elements per segment, default 1): the twist
                       estimator's stiffness (optional; the file's
                       [identity] covers it as the rest)
        """
        if not isinstance(data, Mapping):
            raise BadValueError(f"a calibration must be a table, got {type(data).__name__}")
        unknown = set(data) - {"encoder", "load_cells", "kinematics", "identity", "fit", "twist"}
        if unknown:
            raise UnknownKeyError(f"unknown calibration section(s): {sorted(unknown)}")
        if not isinstance(n_segments, int) or not 1 <= n_segments <= 16:
            raise BadValueError(f"calibration for {n_segments!r} segments: must be 1..16")
        n = CHANNELS_PER_SEGMENT * n_segments
        tables = []
        for section, allowed in (("encoder", _ENCODER_KEYS), ("load_cells", _LOAD_KEYS)):
            table = data.get(section, {})
            if not isinstance(table, Mapping):
                raise BadValueError(f"calibration [{section}] must be a table, got {table!r}")
            bad = set(table) - allowed
            if bad:
                raise UnknownKeyError(f"unknown key(s) in [{section}]: {sorted(bad)}")
            tables.append(table)
        enc_t, lc_t = tables
        enc: dict[str, Any] = {}
        for key, (lo, hi) in _ENCODER_RANGES.items():
            if key in enc_t:
                enc[key] = _number("encoder", key, enc_t[key], lo, hi)
        if "zero_counts" in enc_t:
            enc["zero_counts"] = tuple(
                int(v)
                for v in _numbers(
                    "encoder",
                    "zero_counts",
                    enc_t["zero_counts"],
                    n,
                    POSITION_MIN_COUNTS,
                    POSITION_MAX_COUNTS,
                    integer=True,
                    scalar=False,
                )
            )
        lc: dict[str, Any] = {}
        for key, (lo, hi) in _LOAD_RANGES.items():
            if key in lc_t:
                lc[key] = _numbers("load_cells", key, lc_t[key], n, lo, hi)
        for i, g in enumerate(lc.get("gain_n_per_count", ())):
            if g == 0.0:
                raise BadValueError(
                    f"calibration [load_cells] gain_n_per_count[{i}] = 0: must be non-zero"
                )
        kin = _kinematics(data["kinematics"], n_segments) if "kinematics" in data else None
        ident = _identity(data["identity"]) if "identity" in data else None
        fit = _fit(data["fit"]) if "fit" in data else None
        twist = _twist(data["twist"], n_segments) if "twist" in data else None
        try:
            return cls(
                EncoderScale(n_channels=n, **enc),
                LoadCellCalibration(n_channels=n, **lc),
                kin,
                ident,
                fit,
                twist,
            )
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise BadValueError(f"calibration: {exc}") from exc

    @classmethod
    def from_toml(cls, path: str | Path, n_segments: int = 3) -> Calibration:
        """Load a calibration TOML file (see :meth:`from_mapping` for the schema)."""
        return cls.from_mapping(schema.load_toml(path, "calibration"), n_segments)

    def to_toml(self, header: str = "") -> str:
        """The calibration file's text; :meth:`from_mapping` reads it back to the same
        numbers (bits). ``header``: comment lines put first."""
        e, lc = self.encoder, self.load_cells
        lines = [f"# {line}" if line else "#" for line in header.splitlines()]
        if lines:
            lines.append("")
        ident = self.identity
        if ident is not None:
            lines += ["[identity]", f"robot_digest = {_toml_str(ident.robot_digest)}"]
            if ident.board_id is not None and ident.counts_per_n is not None:
                lines += [
                    f"board_id = {int(ident.board_id)}  # {board_name(ident.board_id)}",
                    f"counts_per_n = {_toml_float(ident.counts_per_n)}",
                ]
            lines += [f"fitted_utc = {_toml_str(ident.fitted_utc)}", ""]
        lines += [
            "[encoder]",
            f"pitch_m = {_toml_float(e.pitch_m)}",
            f"gear_ratio = {_toml_float(e.gear_ratio)}",
            f"counts_per_rev = {_toml_float(e.counts_per_rev)}",
            f"zero_counts = [{', '.join(str(int(z)) for z in e.zero_counts)}]",
            "",
            "[load_cells]",
            f"gain_n_per_count = {_toml_floats(lc.gain_n_per_count)}",
            f"offset_counts = {_toml_floats(lc.offset_counts)}",
            f"tare_n = {_toml_floats(lc.tare_n)}",
            "",
        ]
        kin = self.kinematics
        if kin is not None:
            lines += [
                "[kinematics]",
                f"kappa = {_toml_floats(kin.kappa)}",
                f"theta_c_deg = {_toml_floats([math.degrees(t) for t in kin.theta_c_rad])}",
                f"correction_shape = {_toml_str(kin.correction_shape)}",
                "",
            ]
        tw = self.twist
        if tw is not None:
            lines += [
                "[twist]",
                f"ei_nm2 = {_toml_floats(tw.ei_nm2)}",
                f"gj_nm2 = {_toml_floats(tw.gj_nm2)}",
                f"compliance_m_n = {_toml_floats(tw.compliance_m_n)}",
                *([f"std = {_toml_floats(tw.std)}"] if tw.std else []),
                *([f"pieces = {tw.pieces}"] if tw.pieces != 1 else []),
                "",
            ]
        fit = self.fit
        if fit is not None:
            lines += [
                "[fit]",
                f"groups = {_toml_strings(fit.groups)}",
                f"parameters = {_toml_strings(fit.parameters)}",
                f"values = {_toml_floats(fit.values)}",
                f"std = {_toml_floats(fit.std)}",
                f"prior_std = {_toml_floats(fit.prior_std)}",
                "correlation = ["
                + "".join(f"\n    {_toml_floats(r)}," for r in fit.correlation)
                + ("\n]" if fit.correlation else "]"),
                f"fitted_configs = {_toml_strings(fit.fitted_configs)}",
                f"holdout = {_toml_strings(fit.holdout)}",
                f"residual_std = {_toml_float(fit.residual_std)}",
                f"rank = {int(fit.rank)}",
                f"condition = {_toml_float(fit.condition)}",
                f"warnings = {_toml_strings(fit.warnings)}",
                "",
            ]
            for h in fit.holdout_stats:
                lines += [
                    "[[fit.holdout_stats]]",
                    f"config = {_toml_str(h.config)}",
                    *(f"{k} = {_toml_float(getattr(h, k))}" for k in _STATS_KEYS[1:]),
                    "",
                ]
        return "\n".join(lines).rstrip("\n") + "\n"

    def save(self, path: str | Path, header: str = "") -> None:
        """Write :meth:`to_toml` to ``path`` (a failure names the file)."""
        try:
            Path(path).write_text(self.to_toml(header), encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot write calibration {path}: {exc}") from exc

    def check_applies(
        self,
        robot_digest: str,
        device: BoardIdentity | None,
        *,
        force: bool = False,
        source: str = "calibration",
    ) -> list[str]:
        """Check that this calibration was fitted for this robot and this board.

        ``robot_digest``: ``RobotModel.digest()`` of the robot it is applied to; ``device``:
        what the board reported (``backend.device_info``; None if it reported nothing);
        ``source``: the file's name for messages. A mismatch raises
        :class:`CalibrationMismatchError` naming both sides, unless ``force`` (then it is a
        warning). Returns warnings: a file without ``[identity]`` (old or written by hand),
        a board that reports no identity, a gain far from the board's counts per newton.
        """
        warnings: list[str] = []
        ident = self.identity
        if ident is None:
            warnings.append(
                f"calibration {source} has no [identity] table: not checked against this "
                "robot and board (fit it with `continuum-wrench calibrate` to record them)"
            )
            if device is not None:
                gains = np.abs(np.asarray(self.load_cells.gain_n_per_count, dtype=float))
                cpn = 1.0 / float(np.median(gains))
                if not 0.8 <= cpn / float(device.counts_per_n) <= 1.25:
                    warnings.append(
                        f"calibration {source} reads {cpn:g} counts/N; this board is "
                        f"{board_name(device.board_id)} at {float(device.counts_per_n):g} "
                        "counts/N"
                    )
            return warnings
        problems: list[str] = []
        if ident.robot_digest != robot_digest:
            problems.append(f"for robot {ident.robot_digest}; this robot is {robot_digest}")
        if ident.board_id is None or ident.counts_per_n is None:
            warnings.append(
                f"calibration {source} records no board identity: the board is not checked"
            )
        elif device is None:
            warnings.append(
                f"the board reports no identity: calibration {source} (fitted on "
                f"{ident.board_text()}) is not checked against it"
            )
        elif int(device.board_id) != ident.board_id or not math.isclose(
            float(device.counts_per_n), ident.counts_per_n, rel_tol=COUNTS_PER_N_RTOL
        ):
            problems.append(
                f"on {ident.board_text()}; this board is {board_name(device.board_id)} at "
                f"{float(device.counts_per_n):g} counts/N"
            )
        if problems:
            text = f"calibration {source} was fitted " + "; and ".join(problems)
            if not force:
                raise CalibrationMismatchError(f"{text} (use --force to apply it anyway)")
            warnings.append(f"{text} (applied anyway: --force)")
        return warnings
