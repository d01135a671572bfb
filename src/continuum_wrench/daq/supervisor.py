"""Supervision of the acquisition stream: pure rules, one latched HOLD (DESIGN.md ex. 4).

Every sample the loop reports what it saw; the supervisor turns it into events and a
latched hold. Nothing clears a hold except :meth:`Supervisor.reset` (an explicit operator
action): no fault resumes motion by itself.

| rule              | trigger                                              | code               |
|-------------------|------------------------------------------------------|--------------------|
| sample gap        | samples missing in the sequence (``lost > 0``)       | SAMPLE_GAP         |
| stale sample      | arrival interval > ``stale_after_s``                 | STALE_SAMPLES      |
| device fault      | a typed fault from the backend (fault, heartbeat)    | DEVICE_FAULT       |
| link lost         | the backend disconnected                             | DISCONNECTED       |
| estimator invalid | ``valid`` False for ``invalid_after`` samples in a row | ESTIMATE_INVALID |
| saturation        | a load cell at 0 or 4095 counts                      | SATURATION         |
| recording failed  | the recorder reported a write error                  | RECORDING_FAILED   |

The estimator-invalid rule fires on the transition only (a robot at rest near straight is
invalid for as long as it stays there: one event). It holds only while the motion depends on
the estimate (``motion_active``: teleoperation with force feedback). Planned configuration
moves do not use it, and a move out of a singular pose (the robot powers up straight) must
stay possible. The gap and stale rules start
after ``warmup_samples`` (the first samples after connecting arrive in a burst).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field


class Level(enum.StrEnum):
    INFO = "info"
    WARNING = "warn"  # rcl_interfaces/msg/Log level names
    ERROR = "error"


@dataclass(frozen=True, slots=True)
class SupervisorEvent:
    """One decision of the supervisor (published on ``/events``)."""

    stamp_ns: int
    level: Level
    code: str
    text: str


@dataclass
class SupervisorConfig:
    stale_after_s: float = 0.050  # the device-heartbeat timeout; shorter stalls are caught up
    invalid_after: int = 1
    warmup_samples: int = 50


@dataclass
class Supervisor:
    """Pure rules over per-sample observations; ``holding`` is latched."""

    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    holding: bool = False
    reasons: list[str] = field(default_factory=list)
    _last_arrival_ns: int | None = None
    _invalid_run: int = 0
    _invalid_reported: bool = False
    _saturated_reported: bool = False
    _seen: int = 0
    counts: dict[str, int] = field(default_factory=dict)

    def _event(
        self, stamp_ns: int, level: Level, code: str, text: str, hold: bool = True
    ) -> SupervisorEvent:
        self.counts[code] = self.counts.get(code, 0) + 1
        if hold:
            if not self.holding:
                text = f"{text}; motion held until reset"
            self.holding = True
            if code not in self.reasons:
                self.reasons.append(code)
        return SupervisorEvent(stamp_ns, level, code, text)

    def observe_sample(
        self,
        stamp_ns: int,
        seq: int,
        lost: int,
        valid: bool,
        saturated_channels: list[int],
        motion_active: bool = False,
    ) -> list[SupervisorEvent]:
        """Rules on one good sample."""
        out: list[SupervisorEvent] = []
        self._seen += 1
        if self._seen <= self.config.warmup_samples:
            lost = 0
            self._last_arrival_ns = None
        if lost > 0:
            out.append(
                self._event(
                    stamp_ns,
                    Level.ERROR,
                    "SAMPLE_GAP",
                    f"{lost} sample(s) missing before seq {seq}",
                )
            )
        if self._last_arrival_ns is not None:
            dt = (stamp_ns - self._last_arrival_ns) * 1e-9
            if dt > self.config.stale_after_s:
                out.append(
                    self._event(
                        stamp_ns,
                        Level.WARNING,
                        "STALE_SAMPLES",
                        f"no sample for {dt * 1e3:.1f} ms before seq {seq}",
                    )
                )
        self._last_arrival_ns = stamp_ns
        if valid:
            self._invalid_run = 0
            self._invalid_reported = False
        else:
            self._invalid_run += 1
            if self._invalid_run >= self.config.invalid_after and not self._invalid_reported:
                self._invalid_reported = True
                out.append(
                    self._event(
                        stamp_ns,
                        Level.WARNING,
                        "ESTIMATE_INVALID",
                        "wrench estimate invalid (near-singular pose or bend outside the limits)",
                        hold=motion_active,
                    )
                )
        if saturated_channels:
            if not self._saturated_reported:
                self._saturated_reported = True
                out.append(
                    self._event(
                        stamp_ns,
                        Level.ERROR,
                        "SATURATION",
                        f"load cell(s) {saturated_channels} saturated",
                    )
                )
        else:
            self._saturated_reported = False
        return out

    def observe_fault(self, stamp_ns: int, code: str, text: str) -> list[SupervisorEvent]:
        """A typed error from the backend or a sink (code: DEVICE_FAULT, DISCONNECTED, ...)."""
        self._last_arrival_ns = None  # the stream restarts after a fault
        self._seen = 0
        return [self._event(stamp_ns, Level.ERROR, code, text)]

    def info(self, stamp_ns: int, code: str, text: str) -> SupervisorEvent:
        """An informational event (start, stop, move) that does not hold."""
        return self._event(stamp_ns, Level.INFO, code, text, hold=False)

    def reset(self, stamp_ns: int) -> SupervisorEvent:
        """The explicit operator reset: clears the hold."""
        reasons = ", ".join(self.reasons) or "none"
        self.holding = False
        self.reasons = []
        self._invalid_reported = False
        self._saturated_reported = False
        return self._event(
            stamp_ns, Level.INFO, "RESET", f"hold cleared (was: {reasons})", hold=False
        )
