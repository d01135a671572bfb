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

from continuum_wrench import schema
from continuum_wrench.actuation.messages import FaultCode
from continuum_wrench.errors import BadValueError

__all__ = ["MAX_TIME_S", "FaultPlan"]

#: the latest fault time a scenario may give (about 115 days; ns arithmetic stays exact)
MAX_TIME_S = 1e7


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

    def check_channels(self, n_channels: int, where: str = "[faults]") -> None:
        """Every channel and actuator index of the plan exists on a board of ``n_channels``."""
        for key in ("stuck_channels", "saturated_channels"):
            for i, c in enumerate(getattr(self, key)):
                if not 0 <= c < n_channels:
                    raise BadValueError(
                        f"{where} {key}[{i}] = {c}: no such load-cell channel (0..{n_channels - 1})"
                    )
        k = self.actuator_fault_index
        if not 0 <= k < n_channels:
            raise BadValueError(
                f"{where} actuator_fault_index = {k}: no such actuator (0..{n_channels - 1})"
            )

    @classmethod
    def from_mapping(
        cls, data: Mapping[str, Any], n_channels: int | None = None, where: str = "[faults]"
    ) -> FaultPlan:
        """From a scenario's ``[faults]`` table, strictly: unknown keys, wrong types, times
        < 0, rates outside [0, 1], indices of channels or actuators the board of
        ``n_channels`` does not have, and settings that have no effect (a time without the
        channels it applies to, an actuator fault without its time) are rejected by name.
        """
        if not isinstance(data, Mapping):
            raise BadValueError(f"{where} must be a table, got {type(data).__name__}")
        schema.check_keys(data, where, (), tuple(f.name for f in fields(cls)))
        kw: dict[str, Any] = {}
        for key in ("drop_rate", "corrupt_byte_rate"):
            if key in data:
                kw[key] = _num(data, key, where, 0.0, 1.0, "a probability")
        for key in (
            "stuck_at_s",
            "saturated_at_s",
            "heartbeat_gap_at_s",
            "actuator_fault_at_s",
            "disconnect_at_s",
        ):
            if key in data:
                kw[key] = _num(
                    data, key, where, 0.0, MAX_TIME_S, f"a time in [0, {MAX_TIME_S:g}] s"
                )
        if "heartbeat_gap_s" in data:
            v = data["heartbeat_gap_s"]
            if v == math.inf and not isinstance(v, bool):
                kw["heartbeat_gap_s"] = math.inf  # missing for good
            else:
                kw["heartbeat_gap_s"] = _num(
                    data,
                    "heartbeat_gap_s",
                    where,
                    0.0,
                    MAX_TIME_S,
                    f"a duration in (0, {MAX_TIME_S:g}] s, or inf",
                    lo_open=True,
                )
        for key in ("stuck_channels", "saturated_channels"):
            if key in data:
                kw[key] = _index_list(data[key], key, where)
        for key in ("actuator_fault_index", "seed"):
            if key in data:
                kw[key] = _int(data[key], key, where)
        if "actuator_fault_code" in data:
            kw["actuator_fault_code"] = _code(data["actuator_fault_code"], where)
        for when, what in (
            ("stuck_at_s", "stuck_channels"),
            ("saturated_at_s", "saturated_channels"),
        ):
            if when in data and not kw.get(what):
                raise BadValueError(f"{where} {when} has no effect without {what}")
        for key, when in (
            ("heartbeat_gap_s", "heartbeat_gap_at_s"),
            ("actuator_fault_index", "actuator_fault_at_s"),
            ("actuator_fault_code", "actuator_fault_at_s"),
        ):
            if key in data and when not in data:
                raise BadValueError(f"{where} {key} has no effect without {when}")
        if "seed" in data and not ("drop_rate" in kw or "corrupt_byte_rate" in kw):
            raise BadValueError(
                f"{where} seed has no effect without drop_rate or corrupt_byte_rate"
            )
        plan = cls(**kw)
        if n_channels is not None:
            plan.check_channels(n_channels, where)
        return plan


def _num(
    data: Mapping[str, Any],
    key: str,
    where: str,
    lo: float,
    hi: float,
    what: str,
    lo_open: bool = False,
) -> float:
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise BadValueError(f"{where} {key} = {v!r}: must be {what}")
    try:
        v = float(v)
    except OverflowError:  # a whole number too large for a float
        raise BadValueError(
            f"{where} {key} = a {len(str(v))}-digit number: must be {what}"
        ) from None
    if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or v > hi:
        raise BadValueError(f"{where} {key} = {v!r}: must be {what}")
    return v


def _int(v: Any, key: str, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**63:
        raise BadValueError(f"{where} {key} = {v!r}: must be an integer >= 0")
    return v


def _index_list(v: Any, key: str, where: str) -> tuple[int, ...]:
    if not isinstance(v, list):
        raise BadValueError(f"{where} {key} = {v!r}: must be a list of channel numbers")
    out = []
    for i, c in enumerate(v):
        if isinstance(c, bool) or not isinstance(c, int):
            raise BadValueError(f"{where} {key}[{i}] = {c!r}: must be a channel number")
        if c < 0:
            raise BadValueError(f"{where} {key}[{i}] = {c}: no such load-cell channel")
        out.append(c)
    if len(set(out)) != len(out):
        raise BadValueError(f"{where} {key} = {v!r}: a channel is listed twice")
    return tuple(out)


def _code(v: Any, where: str) -> FaultCode:
    names = ", ".join(c.name for c in FaultCode if c is not FaultCode.NONE)
    if isinstance(v, str):
        try:
            code = FaultCode[v.upper()]
        except KeyError:
            code = None
    elif isinstance(v, int) and not isinstance(v, bool):
        try:
            code = FaultCode(v)
        except ValueError:
            code = None
    else:
        code = None
    if code is None or code is FaultCode.NONE:
        raise BadValueError(f"{where} actuator_fault_code = {v!r}: must be one of {names}")
    return code
