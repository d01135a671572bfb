"""``continuum-wrench teleop``: the acquisition service with the master link and controller.

:func:`run_teleop` runs ``daq.runner.run_service`` (recording, view, signals, shutdown order)
and, through its ``on_start`` hook, binds the UDP endpoint in the service's event loop and
attaches the :class:`~continuum_wrench.teleop.controller.TeleopController`; once the loop
runs it enables motion, moves to the start configuration (``run.psi_deg``) and, with
``enable``, gives the local enable (ARMED: the master's next deadman press engages). The
operator's actions (:class:`TeleopSession`: ``enable``, ``disable``, ``reset``, ``tare``,
``accept``, ``status``) are also read from the console (one word per line on stdin) when
stdin is a terminal or ``console=True``.
"""

from __future__ import annotations

import asyncio
import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.rig import is_simulated as rig_is_simulated
from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.daq.service import AcquisitionService
from continuum_wrench.errors import ContinuumWrenchError, SafetyError
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.controller import TeleopController
from continuum_wrench.teleop.link import MasterLink
from continuum_wrench.teleop.protocol import load_key

__all__ = ["CONSOLE_COMMANDS", "TeleopOptions", "TeleopSession", "run_teleop"]

CONSOLE_COMMANDS = ("enable", "disable", "reset", "tare", "accept", "status")
#: samples the console's ``tare`` averages (the robot unloaded and at rest)
TARE_SAMPLES = 200


def is_simulated(url: str) -> bool:
    """Whether ``url`` names a simulated rig (``registry.is_simulated``)."""
    return rig_is_simulated(url)


@dataclass
class TeleopOptions:
    """``continuum-wrench teleop``: the service options plus the master link's."""

    run: RunOptions
    key_path: Path
    config: TeleopConfig = field(default_factory=TeleopConfig)
    listen: str | None = None  # default: config.link.listen (127.0.0.1:47010)
    enable: bool = False  # the local enable at start (else: console ``enable``)
    console: bool | None = None  # None: when stdin is a terminal
    #: called once the link and controller exist (tests drive the session from here)
    on_ready: Callable[[TeleopSession], Any] | None = None


class TeleopSession:
    """The running teleop service: link, controller, service, and the operator's actions."""

    def __init__(
        self, service: AcquisitionService, link: MasterLink, controller: TeleopController
    ) -> None:
        self.service = service
        self.link = link
        self.controller = controller

    async def enable(self) -> None:
        """Local enable: motion enabled on the backend, teleop ARMED (deadman press engages)."""
        backend = self.service.backend
        if self.service.taring:
            rates = self.service.backend.config.rates
            span = f" ({TARE_SAMPLES / rates.sample_rate_hz:g} s of board time)" if rates else ""
            raise SafetyError(f"a tare is taking its {TARE_SAMPLES} samples{span}: enable after it")
        if self.service.holding:
            held = ", ".join(self.service.hold_reasons)
            raise SafetyError(f"motion is held ({held}); reset first")
        if backend.state is not LifecycleState.ENABLED:
            await backend.enable()
        self.controller.enable()
        self._event("TELEOP_LOCAL_ENABLE", "local enable given by the operator")

    def disable(self) -> None:
        """Withdraw the local enable (the setpoints come to rest)."""
        self.controller.disable()
        self._event("TELEOP_LOCAL_DISABLE", "local enable withdrawn by the operator")

    async def reset(self) -> None:
        """Explicit reset: the service's hold, a latched device fault, the teleop fault.
        Motion stays disabled until ``enable``."""
        svc = self.service
        svc.reset()
        if svc.backend.state is LifecycleState.FAULT:
            await svc.backend.reset_fault()
        self.controller.reset()

    async def tare(self) -> None:
        """Re-zero the load cells on the next samples (robot unloaded and at rest).

        What clears a stuck load cell's latch (``LOAD_CELL_STUCK``); the hold then needs
        ``reset``. Refused while the local enable is given or motion is enabled (the master
        could move the robot during the window); ``enable`` waits for its end."""
        if self.controller.local_enable:
            raise SafetyError("withdraw the local enable (disable) before a tare")
        await self.service.tare(TARE_SAMPLES)

    def accept(self) -> bool:
        """Accept the refused second session (it replaces the active one; re-arm needed)."""
        ok = self.controller.accept_pending_session()
        if ok:
            self._event("LINK_SESSION_ACCEPTED", "the operator accepted the pending session")
        return ok

    def status(self) -> dict[str, Any]:
        c = self.controller
        return {
            "state": c.state.name,
            "local_enable": c.local_enable,
            "session": f"{c.receiver.session:016x}" if c.receiver.session else None,
            "pending_session": (
                f"{c.receiver.pending[0].session:016x}" if c.receiver.pending else None
            ),
            "listen": "{}:{}".format(*self.link.address),
            "counters": c.counters(),
            "service_holding": self.service.holding,
        }

    async def command(self, word: str) -> str:
        """One console command; returns the reply line."""
        word = word.strip().lower()
        try:
            if word == "enable":
                await self.enable()
            elif word == "disable":
                self.disable()
            elif word == "reset":
                await self.reset()
            elif word == "tare":
                await self.tare()
            elif word == "accept":
                if not self.accept():
                    return "no pending session"
            elif word == "status":
                return json.dumps(self.status())
            elif word:
                return f"unknown command {word!r}; one of: {', '.join(CONSOLE_COMMANDS)}"
            else:
                return ""
        except ContinuumWrenchError as exc:
            return f"{word}: {exc}"
        return f"{word}: ok ({self.controller.state.name} next cycle)"

    def _event(self, code: str, text: str) -> None:
        self.service.report(code, text)


def _console(session: TeleopSession, loop: asyncio.AbstractEventLoop) -> None:
    """Read console commands in a daemon thread; run them on the loop."""

    def reply(fut: Any) -> None:
        text = fut.result()
        if text:
            print(text, file=sys.stderr, flush=True)

    def worker() -> None:
        for line in sys.stdin:
            fut = asyncio.run_coroutine_threadsafe(session.command(line), loop)
            fut.add_done_callback(reply)

    threading.Thread(target=worker, name="teleop-console", daemon=True).start()


class _FirstCycle:
    """The controller as the service calls it, noting the loop's first cycle (``ran``)."""

    def __init__(self, controller: TeleopController) -> None:
        self.controller = controller
        self.ran = asyncio.Event()

    def step(self, inp: ControlInput) -> ControlOutput:
        if not self.ran.is_set():
            self.ran.set()
        return self.controller.step(inp)


async def _start(
    session: TeleopSession, ran: asyncio.Event, o: TeleopOptions, result: dict[str, Any]
) -> None:
    """Once the loop runs: enable motion, the start move (``--psi-deg``), the local enable.

    Not before the loop's first cycle: the loop's start blocks it for tens of ms on a busy
    machine (measured: threadpoolctl's library scan in ``AcquisitionService.run``, 10 ms
    on a quiet VM, over 30 ms loaded), and a board enabled meanwhile trips its 50 ms
    host-heartbeat watchdog (HOST_HEARTBEAT_LOST at the start move). The local enable
    comes after the move, so that a press during it cannot be lost.
    """
    service = session.service
    await ran.wait()
    try:
        psi_deg = o.run.psi_deg
        if psi_deg is not None:
            if service.backend.state is not LifecycleState.ENABLED:
                await service.backend.enable()
            psi = np.radians(np.asarray(psi_deg, dtype=float))
            await service.move_to(psi, o.run.move_duration_s)
        if o.enable:
            await session.enable()
    except ContinuumWrenchError as exc:
        if service.stats.stopped_ns:  # the run ended first (--duration, a signal): no failure
            return
        result["move_error"] = " ".join(str(exc).split()) or type(exc).__name__
        session._event("TELEOP_START_FAILED", f"start not completed: {result['move_error']}")


async def run_teleop(o: TeleopOptions) -> dict[str, Any]:
    """Run the teleop service until ``run.duration_s`` or a signal; returns the summary."""
    key = load_key(o.key_path)  # refuse a bad key file before anything starts
    url = o.run.backend_url
    if o.run.psi_deg is not None and not (is_simulated(url) or o.run.enable_motion or o.enable):
        raise SafetyError(f"moving a real rig ({url}) needs --enable-motion as well as --psi-deg")
    holder: dict[str, TeleopSession] = {}
    started: dict[str, Any] = {}

    async def on_start(service: AcquisitionService) -> None:
        link = await MasterLink.open(key, o.config.link, o.config.safety, o.listen)
        limits = service.backend.config.limits
        assert limits is not None
        rates = service.backend.config.rates
        ctl = TeleopController(
            service.model,
            limits,
            key,
            link.receiver,
            link.send,
            o.config,
            control_rate_hz=rates.setpoint_rate_hz if rates is not None else None,
            link_clock_ns=time.monotonic_ns,  # MasterLink stamps datagrams with it
        )
        first = _FirstCycle(ctl)
        service.attach_controller(first)
        session = holder["s"] = TeleopSession(service, link, ctl)
        session._event("TELEOP_LISTEN", "master link on {}:{}".format(*link.address))
        started["task"] = asyncio.get_running_loop().create_task(
            _start(session, first.ran, o, started)
        )
        console = sys.stdin.isatty() if o.console is None else o.console
        if console:
            _console(session, asyncio.get_running_loop())
        if o.on_ready is not None:
            o.on_ready(session)

    # the runner checks the goal before anything opens; _start moves there
    run = replace(
        o.run,
        on_start=on_start,
        enable_motion=o.run.enable_motion or o.enable,
        psi_deg=None,
        goal_psi_deg=o.run.psi_deg,
        # teleoperation is live: the simulated board's time keeps to the master's wall clock
        # but in lockstep with the loop (clock=paced), so a stall of this machine slows the
        # robot instead of faulting it (unless the URL itself says clock=)
        sim_clock=o.run.sim_clock or "paced",
    )
    try:
        summary = await run_service(run)
    finally:
        if "s" in holder:
            holder["s"].link.close()
        task = started.get("task")
        if task is not None:
            if not task.done():
                task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    if started.get("move_error") and not summary.get("move_error"):
        summary["move_error"] = started["move_error"]
        later = summary.get("failure")
        summary["failure"] = f"the teleop start failed: {started['move_error']}" + (
            f"; {later}" if later else ""
        )
    if "s" in holder:
        s = holder["s"]
        summary["teleop"] = {
            **s.status(),
            "feedback_sent": s.controller.feedback_sent,
            "socket_errors": s.link.socket_errors[0],
        }
    return summary
