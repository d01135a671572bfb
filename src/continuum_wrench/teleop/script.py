"""Scripted master trajectories (``continuum-wrench master --script FILE``): TOML as data.

A script is a list of phases played one after another, starting at the master origin::

    rate_hz = 500.0                 # command rate (default 500)

    [[phase]]
    kind = "idle"                   # deadman released (the robot does not follow)
    duration_s = 0.2

    [[phase]]
    kind = "hold"                   # deadman pressed, master still (press = engage)
    duration_s = 0.3

    [[phase]]
    kind = "circle"                 # from the current position, deadman pressed
    radius_m = 0.01
    period_s = 4.0
    turns = 1.0
    plane = "xy"                    # xy, yz or zx of the master frame

    [[phase]]
    kind = "line"                   # straight line by offset_m, smooth (quintic) timing
    offset_m = [0.0, 0.0, 0.005]
    duration_s = 1.0
    clutch = false                  # true: clutch pressed (reposition, robot does not move)

    [[phase]]
    kind = "twist"                  # TWIST commands
    linear_m_s = [0.002, 0.0, 0.0]
    angular_rad_s = [0.0, 0.0, 0.0]
    duration_s = 1.0

Every phase has ``duration_s`` (circles: ``turns * period_s``). Unknown keys are rejected by
name. :meth:`MasterScript.at` gives the command at a time, purely.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.daq.motion import minimum_jerk_at
from continuum_wrench.errors import BadValueError
from continuum_wrench.teleop.protocol import Buttons, Mode

__all__ = ["MasterScript", "Phase"]

_KEYS: dict[str, tuple[str, ...]] = {
    "idle": ("duration_s",),
    "hold": ("duration_s",),
    "circle": ("radius_m", "period_s", "turns", "plane"),
    "line": ("offset_m", "duration_s", "clutch"),
    "twist": ("linear_m_s", "angular_rad_s", "duration_s"),
}
_PLANES = {"xy": (0, 1), "yz": (1, 2), "zx": (2, 0)}
#: the 3-vectors (default zero) each timed phase kind reads
_VECTORS: dict[str, tuple[str, ...]] = {
    "line": ("offset_m",),
    "twist": ("linear_m_s", "angular_rad_s"),
}


@dataclass(frozen=True)
class Phase:
    kind: str
    duration_s: float
    radius_m: float = 0.0
    period_s: float = 1.0
    plane: str = "xy"
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    clutch: bool = False
    linear_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def position(self, start: np.ndarray, t: float) -> np.ndarray:
        """Master position at time t into the phase (pose phases)."""
        if self.kind == "circle":
            i, j = _PLANES[self.plane]
            a = 2.0 * math.pi * t / self.period_s
            p = start.copy()
            p[i] += self.radius_m * (math.cos(a) - 1.0)
            p[j] += self.radius_m * math.sin(a)
            return p
        if self.kind == "line":
            s = minimum_jerk_at(t, self.duration_s)
            return start + s * np.asarray(self.offset_m)
        return start.copy()


@dataclass(frozen=True)
class MasterScript:
    phases: tuple[Phase, ...]
    rate_hz: float = 500.0

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.phases)

    @classmethod
    def from_toml(cls, path: str | Path) -> MasterScript:
        return cls.from_mapping(schema.load_toml(path, "master script"), str(path))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "master script") -> MasterScript:
        """Parse a script; unknown keys and bad values are rejected by name."""
        schema.check_keys(data, source, ("phase",), ("rate_hz",))
        rate = schema.number(data, "rate_hz", source, default=500.0, lo=1.0, hi=1e4)
        raw = data["phase"]
        if not isinstance(raw, list) or not raw:
            raise BadValueError(f"{source}: [[phase]] must be a non-empty array of tables")
        phases = []
        for k, t in enumerate(raw):
            where = f"{source} [[phase]] #{k + 1}"
            if not isinstance(t, Mapping):
                raise BadValueError(f"{where} must be a table")
            kind = t.get("kind")
            if kind not in _KEYS:
                raise BadValueError(f"{where}.kind must be one of {sorted(_KEYS)}, got {kind!r}")
            schema.check_keys(t, where, ("kind",), _KEYS[kind])
            if kind == "circle":
                period = schema.number(t, "period_s", where, lo=1e-3, hi=1e4, lo_open=True)
                turns = schema.number(t, "turns", where, default=1.0, lo=0.0, hi=1e4)
                plane = schema.string(t, "plane", where, "xy")
                if plane not in _PLANES:
                    raise BadValueError(f"{where}.plane must be one of {sorted(_PLANES)}")
                phases.append(
                    Phase(
                        kind,
                        turns * period,
                        radius_m=schema.number(t, "radius_m", where, lo=0.0, hi=1.0),
                        period_s=period,
                        plane=plane,
                    )
                )
                continue
            dur = schema.number(t, "duration_s", where, lo=0.0, hi=1e5)
            fields: dict[str, Any] = {
                name: schema.vector(t, name, where, 3, (0.0, 0.0, 0.0))
                for name in _VECTORS.get(kind, ())
            }
            if kind == "line":
                fields["clutch"] = schema.boolean(t, "clutch", where, False)
            phases.append(Phase(kind, dur, **fields))
        return cls(tuple(phases), rate)

    def at(self, t_s: float) -> tuple[int, int, list[float]] | None:
        """(mode, buttons, 7 values) at ``t_s`` from the start; None after the end."""
        start = np.zeros(3)
        t0 = 0.0
        for ph in self.phases:
            last = ph is self.phases[-1]
            if t_s < t0 + ph.duration_s or (last and t_s <= t0 + ph.duration_s):
                t = t_s - t0
                if ph.kind == "twist":
                    return (
                        int(Mode.TWIST),
                        int(Buttons.DEADMAN),
                        [*ph.linear_m_s, *ph.angular_rad_s, 0.0],
                    )
                buttons = 0 if ph.kind == "idle" else int(Buttons.DEADMAN)
                if ph.clutch:
                    buttons |= int(Buttons.CLUTCH)
                p = ph.position(start, t)
                return int(Mode.POSE), buttons, [*p.tolist(), 1.0, 0.0, 0.0, 0.0]
            start = ph.position(start, ph.duration_s)
            t0 += ph.duration_s
        return None
