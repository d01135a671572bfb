"""Input checks shared by the public estimation API: typed errors, never numpy tracebacks."""

from __future__ import annotations

from typing import Any

import numpy as np

from continuum_wrench.errors import InputError, NonFiniteError, ShapeError
from continuum_wrench.estimation.kinematics import Array


def as_array(value: Any, name: str, last: int | None = None) -> Array:
    """``value`` as a float64 array whose last axis has length ``last`` (if given)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from exc
    if last is not None:
        if arr.ndim == 0 or arr.shape[-1] != last:
            raise ShapeError(f"{name} must have shape (..., {last}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise NonFiniteError(
            f"{name} contains a non-finite value at index {tuple(int(i) for i in bad)}"
        )
    return arr


def broadcast_lead(name_a: str, a: Array, name_b: str, b: Array) -> tuple[Array, Array]:
    """Broadcast the leading (batch) dimensions of two arrays with their own last axes."""
    try:
        lead = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    except ValueError as exc:
        raise ShapeError(
            f"batch shapes of {name_a} {a.shape[:-1]} and {name_b} {b.shape[:-1]} do not match"
        ) from exc
    return (
        np.broadcast_to(a, (*lead, a.shape[-1])),
        np.broadcast_to(b, (*lead, b.shape[-1])),
    )
