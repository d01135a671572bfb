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
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.actuation.messages import (
    ADC_MAX,
    CHANNELS_PER_SEGMENT,
    POSITION_MAX_COUNTS,
    POSITION_MIN_COUNTS,
)
from continuum_wrench.errors import (
    BadValueError,
    ConfigError,
    MissingKeyError,
    NonFiniteError,
    OutOfRangeError,
    ShapeError,
    UnknownKeyError,
)

__all__ = ["Calibration", "EncoderScale", "KinematicCorrections", "LoadCellCalibration"]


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

    def tared(self, mean_counts: Sequence[float] | np.ndarray) -> LoadCellCalibration:
        """A copy whose tare makes ``mean_counts`` (e.g. a mean at no load) read 0 N."""
        raw = (np.asarray(mean_counts, dtype=float) - self._offset) * self._gain
        if raw.shape != (self.n_channels,) or not np.all(np.isfinite(raw)):
            raise ShapeError(f"tare needs {self.n_channels} finite means, got {raw.tolist()}")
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
class Calibration:
    """Everything needed to turn wire counts into SI and back, for one rig."""

    encoder: EncoderScale = field(default_factory=EncoderScale)
    load_cells: LoadCellCalibration = field(default_factory=LoadCellCalibration)
    kinematics: KinematicCorrections | None = None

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
        """
        if not isinstance(data, Mapping):
            raise BadValueError(f"a calibration must be a table, got {type(data).__name__}")
        unknown = set(data) - {"encoder", "load_cells", "kinematics"}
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
        try:
            return cls(
                EncoderScale(n_channels=n, **enc), LoadCellCalibration(n_channels=n, **lc), kin
            )
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise BadValueError(f"calibration: {exc}") from exc

    @classmethod
    def from_toml(cls, path: str | Path, n_segments: int = 3) -> Calibration:
        """Load a calibration TOML file (see :meth:`from_mapping` for the schema)."""
        return cls.from_mapping(schema.load_toml(path, "calibration"), n_segments)
