"""The teleoperation safety supervisor: a state machine as data plus pure rules (DESIGN.md ex. 4).

States and events are Enums; :data:`TRANSITIONS` lists the next state for every
(state, event) pair and :func:`next_state` only looks it up. The controller turns what it
sees each cycle into events (:func:`cycle_events`, pure), folds them through
:func:`next_state`, and publishes every transition as an event on ``/events``.

========  ==================================================================================
DISABLED  no local enable (the service operator's ``--enable`` / console ``enable``)
ARMED     locally enabled; waits for a deadman *press* (released -> pressed) in fresh,
          valid commands. The network alone never leaves ARMED: a session that starts
          with the deadman already held, or a held deadman when the operator enables,
          must be released and pressed again.
ENGAGED   coupled: master motion moves the tip
HOLD      enabled, deadman held, but no fresh valid command for ``command_timeout_s``:
          the setpoints decelerate to rest within the actuator limits and stay there; a
          fresh command resumes
FAULT     latched (backbone force hard limit, a service hold); only RESET leaves it, to
          DISABLED (the local enable must be given again)
========  ==================================================================================

Rules that refuse a command without changing the state (also events, see the controller):
non-finite or out-of-range commands are rejected whole (:func:`check_command`); steps that
would increase a backbone force above the soft limit are refused, retreats pass
(:func:`force_increasing`); more than ``hard_limit_samples`` consecutive samples above the
hard limit is a fault (:func:`hard_limit_run`).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Sequence

import numpy as np

from continuum_wrench.teleop.config import SafetyConfig
from continuum_wrench.teleop.protocol import Command, Mode

__all__ = [
    "TRANSITIONS",
    "Event",
    "State",
    "check_command",
    "cycle_events",
    "force_increasing",
    "hard_limit_run",
    "next_state",
    "run_events",
]


class State(enum.IntEnum):
    DISABLED = 0
    ARMED = 1
    ENGAGED = 2
    HOLD = 3
    FAULT = 4


class Event(enum.Enum):
    ENABLE = "enable"  # local enable present (and motion enabled on the backend)
    DISABLE = "disable"  # local enable withdrawn or backend motion disabled
    DEADMAN_PRESS = "deadman_press"  # fresh valid command, deadman released -> pressed
    DEADMAN_RELEASE = "deadman_release"  # fresh valid command with the deadman released
    COMMAND = "command"  # fresh valid command, deadman held (no edge)
    TIMEOUT = "timeout"  # no fresh valid command for command_timeout_s
    LINK_LOST = "link_lost"  # no valid datagram for link_timeout_s: session ended
    FAULT = "fault"  # hard force limit, service hold
    RESET = "reset"  # explicit operator reset


S, E = State, Event

#: (state, event) -> next state, for every pair (a test checks the table is complete).
TRANSITIONS: dict[tuple[State, Event], State] = {
    **{(S.DISABLED, e): S.DISABLED for e in E},
    (S.DISABLED, E.ENABLE): S.ARMED,
    (S.DISABLED, E.FAULT): S.FAULT,
    **{(S.ARMED, e): S.ARMED for e in E},
    (S.ARMED, E.DISABLE): S.DISABLED,
    (S.ARMED, E.DEADMAN_PRESS): S.ENGAGED,
    (S.ARMED, E.FAULT): S.FAULT,
    **{(S.ENGAGED, e): S.ENGAGED for e in E},
    (S.ENGAGED, E.DISABLE): S.DISABLED,
    (S.ENGAGED, E.DEADMAN_RELEASE): S.ARMED,
    (S.ENGAGED, E.TIMEOUT): S.HOLD,
    (S.ENGAGED, E.LINK_LOST): S.ARMED,
    (S.ENGAGED, E.FAULT): S.FAULT,
    **{(S.HOLD, e): S.HOLD for e in E},
    (S.HOLD, E.DISABLE): S.DISABLED,
    (S.HOLD, E.DEADMAN_PRESS): S.ENGAGED,
    (S.HOLD, E.DEADMAN_RELEASE): S.ARMED,
    (S.HOLD, E.COMMAND): S.ENGAGED,
    (S.HOLD, E.LINK_LOST): S.ARMED,
    (S.HOLD, E.FAULT): S.FAULT,
    **{(S.FAULT, e): S.FAULT for e in E},
    (S.FAULT, E.RESET): S.DISABLED,
}


def next_state(state: State, event: Event) -> State:
    """The supervisor's transition function: a table lookup."""
    return TRANSITIONS[(state, event)]


def run_events(state: State, events: Iterable[Event]) -> State:
    """Fold a cycle's events through :func:`next_state`."""
    for ev in events:
        state = next_state(state, ev)
    return state


def cycle_events(
    *,
    fault: bool,
    enabled: bool,
    link_lost: bool,
    fresh: bool,
    deadman: bool,
    previous_deadman: bool,
    reset: bool = False,
) -> list[Event]:
    """The events of one cycle, in priority order (pure).

    ``fresh``: the newest valid command was received within ``command_timeout_s``;
    ``deadman``: its deadman bit; ``previous_deadman``: the bit of the valid command before
    it in the session when it is new this cycle (True at a session's start: a press must
    be seen), else its own bit. Without a fresh command the cycle is a TIMEOUT.
    """
    out: list[Event] = []
    if reset:
        out.append(E.RESET)
    if fault:
        out.append(E.FAULT)
    out.append(E.ENABLE if enabled else E.DISABLE)
    if link_lost:
        out.append(E.LINK_LOST)
    if not fresh:
        out.append(E.TIMEOUT)
    elif not deadman:
        out.append(E.DEADMAN_RELEASE)
    elif not previous_deadman:
        out.append(E.DEADMAN_PRESS)
    else:
        out.append(E.COMMAND)
    return out


def check_command(cmd: Command, cfg: SafetyConfig) -> str | None:
    """Why a command is rejected whole (non-finite, unknown mode, out of range), or None.

    Total over every float a datagram can carry: NaN (any payload) and +-inf are rejected
    first; magnitudes are ``math.hypot`` (no overflow: 1e308 gives inf or a finite norm,
    never an OverflowError, and no underflow for subnormals). A limit itself is inside:
    |p| <= max_master_position_m, |v| <= max_master_speed_m_s, |w| <= max_master_rate_rad_s
    and 1 - quaternion_tolerance <= |q| <= 1 + quaternion_tolerance (the two bounds as
    computed in binary64) pass; the next float beyond each is rejected.
    """
    v = cmd.values
    if len(v) != 7:
        return f"{len(v)} values, expected 7"
    if not all(math.isfinite(x) for x in v):
        return "non-finite value"
    if cmd.buttons & ~3:
        return f"unknown button bits 0x{cmd.buttons:02x}"
    if cmd.mode == Mode.POSE:
        p = math.hypot(v[0], v[1], v[2])
        if not p <= cfg.max_master_position_m:
            return f"master position {p:.3g} m beyond {cfg.max_master_position_m:g} m"
        qn = math.hypot(v[3], v[4], v[5], v[6])
        tol = cfg.quaternion_tolerance
        if not 1.0 - tol <= qn <= 1.0 + tol:
            return f"orientation quaternion of norm {qn:.4g}, not 1 (tolerance {tol:g})"
        return None
    if cmd.mode == Mode.TWIST:
        s = math.hypot(v[0], v[1], v[2])
        w = math.hypot(v[3], v[4], v[5])
        if not s <= cfg.max_master_speed_m_s:
            return f"twist speed {s:.3g} m/s beyond {cfg.max_master_speed_m_s:g} m/s"
        if not w <= cfg.max_master_rate_rad_s:
            return f"twist rate {w:.3g} rad/s beyond {cfg.max_master_rate_rad_s:g} rad/s"
        if v[6] != 0.0:
            return f"twist command with a non-zero 7th value ({v[6]:.3g})"
        return None
    return f"unknown mode {cmd.mode}"


def force_increasing(
    forces_n: np.ndarray | Sequence[float], step_m: np.ndarray | Sequence[float], soft_n: float
) -> list[int]:
    """Backbones above the soft limit whose force the actuator step would increase.

    A backbone's axial force grows when its actuator pushes further in the direction of
    its load (compression, tau > 0, grows with dq > 0; tension with dq < 0): the axial
    stiffness E A / L (about 0.2 N per micrometre for segment 1) dominates the change.
    A step is a retreat for backbone i when dq_i tau_i <= 0, decided on the signs (no
    overflow or underflow of the product). Fail-safe: a non-finite force is above the
    limit and any non-zero step of its actuator (or a NaN step) counts as an increase.
    """
    tau = forces_n.tolist() if isinstance(forces_n, np.ndarray) else [float(x) for x in forces_n]
    dq = step_m.tolist() if isinstance(step_m, np.ndarray) else [float(x) for x in step_m]
    if len(tau) != len(dq):
        raise ValueError(f"{len(tau)} forces and {len(dq)} steps")
    out = []
    for i, (t, d) in enumerate(zip(tau, dq, strict=True)):  # floats: no array per cycle
        if abs(t) <= soft_n:  # NaN is over
            continue
        if (d > 0.0 and t > 0.0) or (d < 0.0 and t < 0.0) or d != d or (t != t and d != 0.0):
            out.append(i)
    return out


def hard_limit_run(run: int, forces_n: np.ndarray | Sequence[float], hard_n: float) -> int:
    """Consecutive samples with some |tau_i| above the hard limit (0 when none is); a
    non-finite force counts as above it (fail-safe)."""
    tau = forces_n.tolist() if isinstance(forces_n, np.ndarray) else forces_n
    for t in tau:
        if not abs(t) <= hard_n:  # NaN is over
            return run + 1
    return 0
