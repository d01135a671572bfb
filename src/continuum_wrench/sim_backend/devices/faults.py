"""Fault injection plan for the simulated devices (from a scenario's [faults] or code).

Times are seconds since the device started. Transport faults act on the bytes/frames
the device sends (drops, corruption, disconnect); device faults act inside the device
(stuck or saturated channel, heartbeat gap, actuator fault).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from continuum_wrench.actuation.messages import FaultCode
from continuum_wrench.errors import BadValueError, UnknownKeyError

__all__ = ["FaultPlan"]


@dataclass(frozen=True)
class FaultPlan:
    """What goes wrong, and when. All fields optional; the default is a healthy rig."""

    drop_rate: float = 0.0  # probability that a sent frame is lost
    corrupt_byte_rate: float = 0.0  # serial: per byte; CAN: per frame byte (frame destroyed)
    stuck_channels: tuple[int, ...] = ()
    stuck_at_s: float = 0.0
    saturated_channels: tuple[int, ...] = ()
    saturated_at_s: float = 0.0
    heartbeat_gap_at_s: float | None = None  # device heartbeat stops at this time ...
    heartbeat_gap_s: float = math.inf  # ... for this long (inf: missing for good)
    actuator_fault_at_s: float | None = None
    actuator_fault_index: int = 0
    actuator_fault_code: FaultCode = FaultCode.DRIVER
    disconnect_at_s: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop_rate", "corrupt_byte_rate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise BadValueError(f"faults.{name} = {v} is not a probability")
        object.__setattr__(self, "stuck_channels", tuple(int(c) for c in self.stuck_channels))
        object.__setattr__(
            self, "saturated_channels", tuple(int(c) for c in self.saturated_channels)
        )
        try:
            object.__setattr__(self, "actuator_fault_code", FaultCode(self.actuator_fault_code))
        except ValueError as exc:
            raise BadValueError(f"faults.actuator_fault_code: {exc}") from exc

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> FaultPlan:
        """From a scenario's ``[faults]`` table; unknown keys are rejected by name."""
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise UnknownKeyError(f"unknown key(s) in [faults]: {sorted(unknown)}")
        kw = dict(data)
        if isinstance(kw.get("actuator_fault_code"), str):
            try:
                kw["actuator_fault_code"] = FaultCode[kw["actuator_fault_code"].upper()]
            except KeyError as exc:
                raise BadValueError(f"faults.actuator_fault_code: unknown {exc}") from exc
        try:
            return cls(**kw)
        except TypeError as exc:
            raise BadValueError(f"[faults]: {exc}") from exc
