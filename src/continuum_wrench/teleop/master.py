"""The reference master (``continuum-wrench master``): a scripted trajectory or the keyboard.

Both send commands at a fixed rate with absolute deadlines (``time.sleep`` to each one),
read the robot's feedback between commands and print the force received (grams-force and
newtons) and the robot's teleop state by name about ten times a second. They return a
summary: commands sent, feedback datagrams received and their rate, the master-side drop
counts, the states seen (in order of their first feedback, with the script time), whether
the master was ever coupled and whether the robot reported a fault, and the feedback log
if asked for (tests compare it with the simulator's truth). :func:`master_failure` says
whether that session failed (the command line's exit status 3).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from continuum_wrench.constants import G0
from continuum_wrench.errors import InputError
from continuum_wrench.teleop.client import MasterClient
from continuum_wrench.teleop.protocol import FLAG_COUPLED, FLAG_FAULT, Buttons, Feedback, Mode
from continuum_wrench.teleop.safety import State
from continuum_wrench.teleop.script import MasterScript

__all__ = [
    "KEYMAP",
    "keyboard_twist",
    "master_failure",
    "play_keyboard",
    "play_script",
    "state_name",
]

PRINT_PERIOD_S = 0.1

#: key -> (axis, sign) of the keyboard master's twist (master frame)
KEYMAP: dict[str, tuple[int, float]] = {
    "d": (0, +1.0),
    "a": (0, -1.0),
    "w": (1, +1.0),
    "s": (1, -1.0),
    "r": (2, +1.0),
    "f": (2, -1.0),
}


def state_name(value: int) -> str:
    """The teleop state's name (``teleop.safety.State``) of a feedback's state byte."""
    try:
        return State(value).name
    except ValueError:
        return f"UNKNOWN({value})"


def _force_line(fb: Feedback) -> str:
    f = fb.force_n
    g = [v / G0 * 1e3 for v in f]
    n = math.sqrt(sum(v * v for v in f))
    coupled = "coupled" if fb.flags & FLAG_COUPLED else "       "
    return (
        f"F = [{g[0]:+7.2f} {g[1]:+7.2f} {g[2]:+7.2f}] g  |F| = {n:.4f} N  "
        f"{state_name(fb.state):8s}  {coupled}  ack {fb.ack_seq}"
    )


class _Printer:
    """Prints a force line every PRINT_PERIOD_S and notes what every feedback says."""

    def __init__(self, out: TextIO | None, clock: Callable[[], float]) -> None:
        self.out = out
        self.clock = clock
        self.t0 = clock()
        self.last = -math.inf
        self.states: dict[str, float] = {}  # state name -> script time of its first feedback
        self.coupled = False
        self.fault = False

    def __call__(self, fb: Feedback | None) -> None:
        if fb is None:
            return
        name = state_name(fb.state)
        if name not in self.states:
            self.states[name] = round(self.clock() - self.t0, 3)
        self.coupled |= bool(fb.flags & FLAG_COUPLED)
        self.fault |= bool(fb.flags & FLAG_FAULT) or fb.state == State.FAULT
        if self.out is None:
            return
        now = self.clock()
        if now - self.last >= PRINT_PERIOD_S:
            self.last = now
            self.out.write(_force_line(fb) + "\n")
            self.out.flush()


def _summary(
    client: MasterClient,
    sent: int,
    elapsed_s: float,
    log: list[Any],
    seen: _Printer,
    pressed: bool,
) -> dict[str, Any]:
    fb = client.latest
    return {
        "session": f"{client.session:016x}",
        "commands_sent": sent,
        "feedback_received": client.received,
        "feedback_rate_hz": client.received / elapsed_s if elapsed_s > 0 else 0.0,
        "feedback_drops": {k: v for k, v in client.counts.items() if k != "accepted"},
        "last_force_n": list(fb.force_n) if fb else None,
        "last_state": state_name(fb.state) if fb else None,
        "states_seen_s": dict(seen.states),
        "deadman_pressed": pressed,
        "engaged": seen.coupled,
        "fault_seen": seen.fault,
        "duration_s": elapsed_s,
        "feedback_log": log,
    }


def master_failure(summary: dict[str, Any], address: str) -> str | None:
    """One line saying why a master session failed, or None: no feedback at all, the robot
    reported a fault, or the deadman was pressed and the robot never coupled."""
    secs = f"{summary['duration_s']:.1f} s"
    if not summary["feedback_received"]:
        return (
            f"no feedback from the robot at {address} in {secs} of sending "
            "(no teleop service listening there, or another key)"
        )
    seen = ", ".join(f"{k} at {v:g} s" for k, v in summary["states_seen_s"].items())
    if summary.get("ready_s", 0.0) is None and not summary["fault_seen"]:
        return (
            f"the robot at {address} did not report ARMED within "
            f"{summary['ready_timeout_s']:g} s (states seen: {seen}); it needs the local "
            "enable (--enable or `enable` on the teleop console)"
        )
    if summary["fault_seen"]:
        return (
            f"the robot reported FAULT (states seen: {seen}); its fault is latched until "
            "`reset` on the teleop console"
        )
    if summary["deadman_pressed"] and not summary["engaged"]:
        return (
            f"the robot never engaged in {secs} with the deadman pressed (states seen: "
            f"{seen}); it needs the local enable (--enable or `enable` on the console) and "
            "a deadman press after a release"
        )
    return None


def play_script(
    client: MasterClient,
    script: MasterScript,
    *,
    out: TextIO | None = sys.stdout,
    keep_log: bool = False,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    stop: Callable[[], bool] = lambda: False,
    ready_timeout_s: float = 0.0,
) -> dict[str, Any]:
    """Play ``script`` at its rate; returns the summary (module doc).

    With ``ready_timeout_s`` > 0 the script starts only once the robot reports ARMED (its
    local enable given, its start move done: a press before that would not engage), for
    at most that long, sending released-deadman commands meanwhile; the summary's
    ``ready_s`` is how long that took (None: it never did, or it reported FAULT, and
    nothing was played). With ``keep_log`` the summary's ``feedback_log`` lists (script
    time s, command seq, Feedback) for every valid feedback datagram received.
    """
    period = 1.0 / script.rate_hz
    log: list[Any] = []
    show = _Printer(out, clock)
    sent = 0
    ready_s: float | None = 0.0
    if ready_timeout_s > 0:
        sent, ready_s = _wait_armed(client, show, period, ready_timeout_s, clock, sleep, stop)
        if ready_s is None:
            summary = _summary(client, sent, clock() - show.t0, log, show, False)
            return {**summary, "ready_s": None, "ready_timeout_s": ready_timeout_s}
        if out is not None:
            out.write(
                f"robot ARMED after {ready_s:.2f} s: playing the script ({script.duration_s:g} s)\n"
            )
    t0 = clock()
    k = 0
    pressed = False
    while not stop():
        t = k * period
        cmd = script.at(t)
        if cmd is None:
            break
        mode, buttons, values = cmd
        pressed |= bool(buttons & Buttons.DEADMAN)
        seq = client.send(mode, buttons, values)
        sent += 1
        k += 1
        # every feedback datagram waits in the socket buffer: read them once per command
        for fb in client.poll_all():
            if keep_log:
                log.append((clock() - t0, seq, fb))
            show(fb)
        wait = t0 + k * period - clock()
        if wait > 0:
            sleep(wait)
    summary = _summary(client, sent, clock() - t0, log, show, pressed)
    return {**summary, "ready_s": ready_s, "ready_timeout_s": ready_timeout_s}


def _wait_armed(
    client: MasterClient,
    show: _Printer,
    period: float,
    timeout_s: float,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
    stop: Callable[[], bool],
) -> tuple[int, float | None]:
    """Send released-deadman commands until a feedback says ARMED (commands sent, seconds
    it took) or ``timeout_s`` passed or FAULT came (commands sent, None)."""
    if show.out is not None:
        show.out.write(
            "waiting up to {:g} s for the robot at {}:{} to report ARMED (local enable "
            "given, start move done)\n".format(timeout_s, *client.address)
        )
        show.out.flush()
    t0 = clock()
    sent = 0
    while not stop() and clock() - t0 < timeout_s:
        client.send_pose([0.0, 0.0, 0.0], deadman=False)
        sent += 1
        for fb in client.poll_all():
            show(fb)
            if fb.state == State.ARMED:
                return sent, clock() - t0
            if fb.state == State.FAULT:
                return sent, None
        wait = t0 + sent * period - clock()
        if wait > 0:
            sleep(wait)
    return sent, None


def keyboard_twist(keys: str, speed_m_s: float) -> list[float]:
    """The twist (6 values + 0) for the keys held in this period (KEYMAP)."""
    v = [0.0] * 7
    for ch in keys:
        if ch in KEYMAP:
            axis, sign = KEYMAP[ch]
            v[axis] = sign * speed_m_s
    return v


def play_keyboard(
    client: MasterClient,
    *,
    speed_m_s: float = 0.005,
    rate_hz: float = 200.0,
    stdin: TextIO = sys.stdin,
    out: TextIO = sys.stdout,
) -> dict[str, Any]:
    """Keyboard master (TWIST mode): a/d, s/w, f/r move -x/+x, -y/+y, -z/+z at
    ``speed_m_s`` while held; space toggles the deadman; c toggles the clutch; q quits.

    Needs a terminal (raw mode through termios).
    """
    import select
    import termios
    import tty

    if not stdin.isatty():
        raise InputError("--keyboard needs an interactive terminal; use --script FILE otherwise")
    fd = stdin.fileno()
    old = termios.tcgetattr(fd)
    deadman = clutch = pressed = False
    period = 1.0 / rate_hz
    hold_s = 0.15  # a key counts as held this long after its last repeat
    held: dict[str, float] = {}
    sent = 0
    t0 = time.monotonic()
    show = _Printer(out, time.monotonic)
    out.write("keyboard master: space = deadman, c = clutch, a/d s/w f/r = -+x -+y -+z, q = quit\n")
    try:
        tty.setcbreak(fd)
        while True:
            now = time.monotonic()
            while select.select([fd], [], [], 0)[0]:
                ch = stdin.read(1)
                if ch == "q":
                    return _summary(client, sent, now - t0, [], show, pressed)
                if ch == " ":
                    deadman = not deadman
                elif ch == "c":
                    clutch = not clutch
                else:
                    held[ch] = now
            keys = "".join(k for k, t in held.items() if now - t < hold_s)
            buttons = (Buttons.DEADMAN if deadman else 0) | (Buttons.CLUTCH if clutch else 0)
            pressed |= deadman
            client.send(Mode.TWIST, buttons, keyboard_twist(keys, speed_m_s))
            sent += 1
            show(client.poll())
            time.sleep(max(0.0, period - (time.monotonic() - now)))
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)
