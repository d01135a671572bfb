"""Supervision of the acquisition stream: pure rules, one latched HOLD (DESIGN.md ex. 4).

Every sample the loop reports what it saw; the supervisor turns it into events and a
latched hold. Nothing clears a hold except :meth:`Supervisor.reset` (an explicit operator
action): no fault resumes motion by itself. A stuck load cell needs more: its latch is
cleared only by a re-tare (:meth:`Supervisor.tared`, from ``AcquisitionService.tare``);
until then a reset keeps the hold and the estimate stays invalid.

| rule              | trigger                                                | code             |
|-------------------|--------------------------------------------------------|------------------|
| sample gap        | samples missing in the sequence (``lost > 0``)         | SAMPLE_GAP       |
| stale sample      | arrival interval > ``stale_after_s``                   | STALE_SAMPLES    |
| loop overrun      | loop clock - arrival stamp > ``overrun_budget_s``      | LOOP_OVERRUN     |
| device fault      | a typed fault from the backend (fault, heartbeat)      | DEVICE_FAULT     |
| link lost         | the backend disconnected                               | DISCONNECTED     |
| estimator invalid | ``valid`` False for ``invalid_after`` samples in a row | ESTIMATE_INVALID |
| saturation        | a load cell at 0 or 4095 counts                        | SATURATION       |
| stuck load cell   | a channel flagged STUCK (``stuck_window`` equal counts) | LOAD_CELL_STUCK |
| recording failed  | the recorder reported a write error                    | RECORDING_FAILED |

Reactions and detection bounds (samples at 1 kHz; tests/daq/test_fault_reactions.py
measures them on the simulated rig):

| code            | detected on                               | estimate         | cleared by   |
|-----------------|-------------------------------------------|------------------|--------------|
| SAMPLE_GAP      | the first sample after the loss           | unchanged        | reset        |
| STALE_SAMPLES   | the first sample after the silence        | unchanged        | reset        |
| LOOP_OVERRUN    | the first sample older than the budget    | unchanged        | reset        |
| SATURATION      | the saturated sample itself               | invalid while so | reset        |
| LOAD_CELL_STUCK | the STUCK flag: ``stuck_window`` (250) equal | invalid (latch) | tare + reset |

Every one of them holds motion (the service disables it on the board) with one event.
The backbone force limit is the teleop controller's (``TELEOP_FORCE_HARD_LIMIT`` after
``hard_limit_samples`` = 3 samples over it, through the service's control hook: a fault,
so a hold until reset).

The loop-overrun rule (motion commanded from old data: a loop that falls behind keeps
moving) compares, on every sample, the loop's clock when it supervises the sample (before
any setpoint of that cycle) with the sample's arrival stamp. It holds on the first sample
older than ``overrun_budget_s`` (default: ``stale_after_s``, 50 ms), so no setpoint is
ever computed from a sample older than the budget. A loop that loses d ms on every 1 ms sample holds
budget / d samples after it starts to fall behind (measured with the default: 100 at
d = 0.5 ms, 25 at d = 2 ms); a loop that stops for longer than the budget, on the first
sample after it. The default is the device-heartbeat timeout (as ``stale_after_s``, and
the board's watchdog): on the 2-core VM, quiet, the README demo's oldest sample was
16.6 ms (10 s run; 2.5 ms during its move), so 20 ms would trip now and then; with one
other busy process, 40-65 ms during the move (a hold, as it should be).
It measures the queue wait in the host (the loop slower than the stream), not the stalls
before arrival, which are the stale rule's (``stale_after_s``); the service does not give
it the samples queued before its loop started.
A late cycle of a few ms (the 2-core VM shows several a minute) stays far below it.
One event per hold, with the measured age and the budget; not evaluated while motion is
already held (the hold's own disable makes the next samples wait), re-armed by reset.

A stuck channel (its counts unchanged for the backend's ``stuck_window`` samples, status
bit STUCK, not at an ADC rail: a saturated channel is constant by nature and is the
saturation rule's) latches per channel, holds, and makes :attr:`Supervisor.sensors_ok`
False, which the service publishes as ``valid = False``: the force limits of teleoperation
rely on these cells. The channel recovering does not clear it, nor does a reset alone.
Saturation makes the estimate invalid only while a channel is saturated.

The estimator-invalid rule fires on the transition only (a robot at rest near straight is
invalid for as long as it stays there: one event). It holds only while the motion depends on
the estimate (``motion_active``: teleoperation with force feedback). Planned configuration
moves do not use it, and a move out of a singular pose (the robot powers up straight) must
stay possible. The gap, stale and overrun rules start
after ``warmup_samples`` (the first samples after connecting arrive in a burst).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = [
    "TARE_LATCHED",
    "Level",
    "Supervisor",
    "SupervisorConfig",
    "SupervisorEvent",
]

#: codes whose latch a reset alone does not clear (a re-tare must come first)
TARE_LATCHED = ("LOAD_CELL_STUCK",)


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
    #: a sample older than this when the loop supervises it (loop clock - arrival stamp)
    #: holds motion (LOOP_OVERRUN). None: ``stale_after_s`` (both rules bound how old the
    #: data behind a setpoint may be: relaxing one, as ``--stale-after-s`` does, relaxes
    #: both); ``math.inf`` turns the rule off
    overrun_budget_s: float | None = None

    def __post_init__(self) -> None:
        if self.overrun_budget_s is None:
            self.overrun_budget_s = self.stale_after_s


@dataclass
class Supervisor:
    """Pure rules over per-sample observations; ``holding`` is latched."""

    config: SupervisorConfig = field(default_factory=SupervisorConfig)
    holding: bool = False
    reasons: list[str] = field(default_factory=list)
    #: samples of unchanged counts behind the STUCK flag (the backend's ``stuck_window``;
    #: the service sets it), for the event's text
    stuck_window: int = 250
    #: False while the load cells cannot be trusted (a stuck channel latched until re-tare,
    #: or a channel saturated on the last sample): the estimate is published invalid
    sensors_ok: bool = True
    #: channels latched stuck (cleared only by :meth:`tared`)
    stuck_latched: set[int] = field(default_factory=set)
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
        saturated_channels: Sequence[int],
        motion_active: bool = False,
        stuck_channels: Sequence[int] = (),
        now_ns: int | None = None,
    ) -> list[SupervisorEvent]:
        """Rules on one good sample.

        ``stuck_channels``: channels flagged STUCK and not saturated (``Sample``);
        ``now_ns``: the loop's clock when it supervises the sample, before any setpoint of
        the cycle (None: no overrun rule for this sample).
        """
        out: list[SupervisorEvent] = []
        self._seen += 1
        warm = self._seen > self.config.warmup_samples
        if not warm:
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
        if (
            now_ns is not None
            and warm
            and not self.holding  # already held (disabling motion itself makes samples wait)
            and now_ns - stamp_ns > self.config.overrun_budget_s * 1e9
        ):
            age_ms = (now_ns - stamp_ns) * 1e-6
            out.append(
                self._event(
                    now_ns,
                    Level.WARNING,
                    "LOOP_OVERRUN",
                    f"sample seq {seq} was {age_ms:.1f} ms old when the loop reached it "
                    f"(budget {self.config.overrun_budget_s * 1e3:g} ms): the loop is "
                    "falling behind the stream",
                )
            )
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
                        f"load cell(s) {list(saturated_channels)} saturated; "
                        "estimate invalid while saturated",
                    )
                )
        else:
            self._saturated_reported = False
        if stuck_channels:
            new = [c for c in stuck_channels if c not in self.stuck_latched]
            if new:
                self.stuck_latched.update(new)
                w = self.stuck_window
                first = (seq - (w - 1)) % 65536
                out.append(
                    self._event(
                        stamp_ns,
                        Level.ERROR,
                        "LOAD_CELL_STUCK",
                        f"load cell(s) {new} stuck: the same counts on {w} samples in a row "
                        f"(seq {first}..{seq}); estimate invalid until a re-tare",
                    )
                )
        self.sensors_ok = not (self.stuck_latched or saturated_channels)
        return out

    def observe_fault(self, stamp_ns: int, code: str, text: str) -> list[SupervisorEvent]:
        """A typed error from the backend or a sink (code: DEVICE_FAULT, DISCONNECTED, ...)."""
        self._last_arrival_ns = None  # the stream restarts after a fault
        self._seen = 0
        return [self._event(stamp_ns, Level.ERROR, code, text)]

    def info(self, stamp_ns: int, code: str, text: str) -> SupervisorEvent:
        """An informational event (start, stop, move) that does not hold."""
        return self._event(stamp_ns, Level.INFO, code, text, hold=False)

    def tared(self, stamp_ns: int) -> SupervisorEvent | None:
        """The load cells were re-zeroed: clears the stuck latch (the hold stays until reset).

        Returns the event that says so, or None when nothing was latched.
        """
        if not self.stuck_latched:
            return None
        channels = sorted(self.stuck_latched)
        self.stuck_latched.clear()
        self.sensors_ok = True
        return self._event(
            stamp_ns,
            Level.INFO,
            "STUCK_CLEARED",
            f"stuck latch of load cell(s) {channels} cleared by the re-tare"
            + ("; reset clears the hold" if self.holding else ""),
            hold=False,
        )

    def reset(self, stamp_ns: int) -> SupervisorEvent:
        """The explicit operator reset: clears the hold, unless a stuck load cell is latched
        (then the hold stays, for that reason only, until a re-tare)."""
        reasons = ", ".join(self.reasons) or "none"
        self._invalid_reported = False
        self._saturated_reported = False
        if self.stuck_latched:
            self.holding = True
            self.reasons = [r for r in self.reasons if r in TARE_LATCHED] or ["LOAD_CELL_STUCK"]
            return self._event(
                stamp_ns,
                Level.WARNING,
                "RESET",
                f"hold kept (was: {reasons}): load cell(s) {sorted(self.stuck_latched)} "
                "latched stuck; re-tare, then reset",
                hold=False,
            )
        self.holding = False
        self.reasons = []
        return self._event(
            stamp_ns, Level.INFO, "RESET", f"hold cleared (was: {reasons})", hold=False
        )
