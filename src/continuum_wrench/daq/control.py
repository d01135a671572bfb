"""The per-cycle motion-control hook of the acquisition service (teleoperation plugs in here).

A controller is called once per sample, after the estimate and the service's supervision,
with what the loop knows (:class:`ControlInput`), and answers with the setpoints to write
this cycle and the decisions it took (:class:`ControlOutput`). The service does the I/O:
it writes the setpoints (never while it holds, while motion is disabled or while a planned
move runs), publishes the controller's events on ``/events`` and its records on their
topics, and latches a fault (hold + event) when the controller reports one.

``motion_active`` tells the service supervisor that the motion depends on the estimate
(force-fed teleoperation): from the next sample an invalid estimate holds motion.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.daq.pipeline import CycleEstimate

__all__ = ["EVENT_LEVELS", "ControlInput", "ControlOutput", "Controller"]

#: levels a controller event may have (rcl_interfaces/msg/Log names, as /events)
EVENT_LEVELS = ("info", "warn", "error")


@dataclass(frozen=True, slots=True)
class ControlInput:
    """One cycle as the controller sees it (SI)."""

    now_ns: int  # loop clock when the controller is called
    stamp_ns: int  # arrival stamp of the sample
    seq: int
    positions_m: NDArray[np.float64]  # (3n,) actuator positions reported by the board
    forces_n: NDArray[np.float64]  # (3n,) measured backbone forces, + = compression
    estimate: CycleEstimate
    holding: bool  # the service supervisor holds motion (latched until reset)
    enabled: bool  # the backend is in the ENABLED state


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """The controller's answer for one cycle."""

    setpoints_m: NDArray[np.float64] | None = None  # (3n,) actuator setpoints, or none
    motion_active: bool = False  # the commanded motion feeds back the estimate
    events: Sequence[tuple[str, str, str]] = ()  # (level, code, text) for /events
    fault: tuple[str, str] | None = None  # (code, text): latch a fault and hold motion
    records: Sequence[tuple[str, Mapping[str, Any]]] = ()  # extra (topic, record)


class Controller(Protocol):
    """Anything the service calls once per cycle to command motion."""

    def step(self, inp: ControlInput) -> ControlOutput: ...
