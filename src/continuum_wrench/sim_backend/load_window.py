"""When a scenario's ``[[load]]`` acts: its ``start_s`` / ``end_s`` / ``ramp_s`` keys and the
0..1 activity they give, shared by every kind of load (``plant.Load``, ``tissue.TissueLoad``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from continuum_wrench import schema

__all__ = ["TIME_KEYS", "TimedLoad", "time_window"]

#: the optional keys of every ``[[load]]`` table that say when it acts
TIME_KEYS = ("start_s", "end_s", "ramp_s")


def time_window(table: Mapping[str, Any], where: str) -> tuple[float, float, float]:
    """(start_s, end_s, ramp_s) of a ``[[load]]`` table, range-checked by name."""
    start = schema.number(table, "start_s", where, default=0.0, lo=0.0)
    end = schema.number(table, "end_s", where, default=math.inf, lo=start)
    ramp = schema.number(table, "ramp_s", where, default=0.0, lo=0.0, hi=3600.0)
    return start, end, ramp


class TimedLoad:
    """What every load shares: its window (``start_s``, ``end_s``, ``ramp_s``, fields of the
    dataclass that mixes this in) and the activity :meth:`scale` it gives."""

    __slots__ = ()
    start_s: float
    end_s: float
    ramp_s: float

    def scale(self, t_s: float) -> float:
        """0..1 activity at time t_s (linear ramp in after start_s, off from end_s)."""
        if t_s < self.start_s or t_s >= self.end_s:
            return 0.0
        if self.ramp_s > 0.0:
            return min(1.0, (t_s - self.start_s) / self.ramp_s)
        return 1.0
