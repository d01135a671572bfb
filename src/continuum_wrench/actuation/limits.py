"""Command limits for actuator setpoints: a pure module (no I/O, no clock, no state).

A setpoint vector is accepted only if every value is finite, inside its actuator's
position window, and the step from the previous accepted command respects the velocity
and acceleration limits for the time step given by the caller. Rejections raise
CommandError naming the actuator, the value and the limit; nothing is clipped silently.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from continuum_wrench.errors import CommandError, ShapeError

__all__ = ["CommandLimits", "MotionState", "check_setpoints"]


@dataclass(frozen=True)
class CommandLimits:
    """Per-actuator position window and shared velocity / acceleration limits (SI)."""

    position_min_m: tuple[float, ...]
    position_max_m: tuple[float, ...]
    velocity_max_m_s: float = 0.02
    acceleration_max_m_s2: float = 2.0

    def __post_init__(self) -> None:
        lo, hi = self.position_min_m, self.position_max_m
        if len(lo) != len(hi) or not lo:
            raise ShapeError(f"position limits have {len(lo)} and {len(hi)} entries")
        for k, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ShapeError(f"actuator {k}: position window [{a}, {b}] is not valid")
        for name in ("velocity_max_m_s", "acceleration_max_m_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ShapeError(f"{name} must be positive and finite, got {v}")

    @classmethod
    def symmetric(
        cls,
        n_channels: int = 9,
        stroke_m: float = 0.01,
        velocity_max_m_s: float = 0.02,
        acceleration_max_m_s2: float = 2.0,
    ) -> CommandLimits:
        """Every actuator limited to [-stroke_m, +stroke_m]."""
        return cls(
            (-stroke_m,) * n_channels,
            (stroke_m,) * n_channels,
            velocity_max_m_s,
            acceleration_max_m_s2,
        )

    @property
    def n_channels(self) -> int:
        return len(self.position_min_m)


@dataclass(frozen=True)
class MotionState:
    """The last accepted command and the velocity it implied."""

    positions_m: tuple[float, ...]
    velocities_m_s: tuple[float, ...]


def check_setpoints(
    limits: CommandLimits,
    positions_m: Sequence[float] | np.ndarray,
    previous: MotionState | None = None,
    dt_s: float | None = None,
) -> MotionState:
    """Validate one setpoint vector; return the new motion state or raise CommandError.

    With ``previous`` and ``dt_s`` the step is checked against the velocity limit
    ``|x - x_prev| / dt <= v_max`` and the acceleration limit
    ``|v - v_prev| / dt <= a_max`` (v_prev from ``previous``). Without them only
    finiteness and the position window are checked and the velocity is taken as zero.
    A tolerance of 1e-9 relative absorbs rounding.
    """
    x = np.asarray(positions_m, dtype=float)
    n = limits.n_channels
    if x.shape != (n,):
        raise CommandError(f"expected {n} actuator positions, got shape {x.shape}")
    finite = np.isfinite(x)
    if not finite.all():
        k = int(np.argmin(finite))
        raise CommandError(f"actuator {k}: non-finite setpoint {x[k]!r}")
    lo, hi = np.asarray(limits.position_min_m), np.asarray(limits.position_max_m)
    out = (x < lo) | (x > hi)
    if out.any():
        k = int(np.argmax(out))
        raise CommandError(
            f"actuator {k}: setpoint {x[k]:.6g} m outside [{lo[k]:.6g}, {hi[k]:.6g}] m"
        )
    if previous is None or dt_s is None:
        return MotionState(tuple(x.tolist()), (0.0,) * n)
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise CommandError(f"time step must be positive and finite, got {dt_s!r}")
    if len(previous.positions_m) != n:
        raise CommandError(f"previous state has {len(previous.positions_m)} actuators")
    v = (x - np.asarray(previous.positions_m)) / dt_s
    _check_bound(v, limits.velocity_max_m_s, "velocity", "m/s")
    a = (v - np.asarray(previous.velocities_m_s)) / dt_s
    _check_bound(a, limits.acceleration_max_m_s2, "acceleration", "m/s^2")
    return MotionState(tuple(x.tolist()), tuple(v.tolist()))


def _check_bound(values: np.ndarray, limit: float, what: str, unit: str) -> None:
    """CommandError naming the first actuator whose |value| exceeds ``limit`` (1e-9 rel.)."""
    over = np.abs(values) > limit * (1 + 1e-9)
    if over.any():
        k = int(np.argmax(over))
        raise CommandError(
            f"actuator {k}: {what} {values[k]:.6g} {unit} exceeds {limit:.6g} {unit}"
        )
