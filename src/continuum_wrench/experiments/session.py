"""An experiment session: backend + acquisition service + MCAP recording + sample windows.

Composed as ``daq.runner`` composes ``continuum-wrench run`` (same model, calibration and
recording attachments, so the file replays), but driven by an experiment script instead
of a duration: ``async with Session(options) as s:`` opens everything and runs the
service loop in a task; ``await s.move_to(psi)``, ``await s.window(n)`` (means over the
next n samples), ``s.event(code, text)`` (an ``/events`` record), ``s.set_loads(...)`` (a
simulated rig only). Leaving the block stops the loop, disables motion, finishes the
recording and closes the backend.

Without a calibration file the load cells are read with the range the board reports
(DEVICE_INFO); a calibration file is checked against the robot and the board once the
link is open (``Calibration.check_applies``; ``force_calibration`` applies a mismatched
one with a warning).

The simulated rig runs on the virtual clock by default (``sim://?clock=virtual``: the
board in lockstep with the host), so that an experiment gives the same numbers on a quiet
or a busy machine and runs as fast as the two processes can compute; a URL with
``clock=real`` keeps real time. Windows count samples, not wall time.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.actuation.backend import Backend
from continuum_wrench.actuation.units import Calibration
from continuum_wrench.daq.rig import Rig, RigOptions
from continuum_wrench.daq.rig import is_simulated as rig_is_simulated
from continuum_wrench.daq.service import AcquisitionService
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.errors import BackendStateError, SafetyError
from continuum_wrench.logging import (
    BackboneState,
    CycleTiming,
    EstimateQuality,
    Event,
    IdleTimeSink,
    LoadCellRaw,
    RobotConfiguration,
    SimTruthWrench,
    WrenchEstimate,
)

__all__ = [
    "ExperimentOptions",
    "SampleCollector",
    "Session",
    "SessionOptions",
    "Window",
    "is_simulated",
]


#: actuators within this of their last setpoint count as arrived (16 encoder counts)
SETTLED_M = 2e-6


def is_simulated(url: str) -> bool:
    """True for the simulated rigs (``sim://``, ``sim+serial://``: ``registry.is_simulated``)."""
    return rig_is_simulated(url)


@dataclass(kw_only=True)
class ExperimentOptions:
    """What ``bench run`` and ``palpate`` take alike: the rig, the robot, the outputs."""

    backend_url: str = "sim://"
    out_dir: Path = Path("experiment")
    config_path: Path | None = None
    calibration_path: Path | None = None
    scenario: str | Path | Mapping[str, Any] | None = None  # [plant]/[device]; sim only
    enable_motion: bool = False  # required to move a real rig
    progress: bool = True  # on stderr (continuum_wrench.progress); False: silent
    plots: bool = True
    #: the per-sample estimator: "paper" (eqs. 16/17) or "twist" (daq.pipeline.make_estimator)
    estimator: str = "paper"


@dataclass
class SessionOptions:
    """What an experiment session needs (paths for files; SI)."""

    backend_url: str = "sim://"
    config_path: Path | None = None
    calibration_path: Path | None = None
    record_path: Path | None = None
    scenario: str | Path | Mapping[str, Any] | None = None  # sim only
    enable_motion: bool = False  # required to move a real rig
    stale_after_s: float = 0.5
    attachments: Mapping[str, str] = field(default_factory=dict)
    run_params: Mapping[str, Any] = field(default_factory=dict)
    backend_options: Mapping[str, Any] = field(default_factory=dict)
    #: apply a calibration fitted for another robot or board (``--force``), with a warning
    force_calibration: bool = False
    #: the simulator's clock when the URL names none (module doc)
    sim_clock: str = "virtual"
    #: the per-sample estimator: "paper" (eqs. 16/17) or "twist" (daq.pipeline.make_estimator)
    estimator: str = "paper"


@dataclass(frozen=True)
class Window:
    """Means over a window of samples (SI)."""

    n: int
    positions_m: np.ndarray  # (3n,)
    counts: np.ndarray  # (3n,) raw ADC counts
    forces_n: np.ndarray  # (3n,)
    wrench: np.ndarray  # (6,) estimate (force N, moment N m)
    wrench_std: np.ndarray  # (6,) sample standard deviation over the window
    truth_wrench: np.ndarray | None  # (6,) the simulator's applied wrench, or None
    psi: np.ndarray  # (2n,) mean estimated configuration
    chi: float
    valid_fraction: float
    start_ns: int
    end_ns: int


_RAW, _STATE, _CONFIG = LoadCellRaw.topic, BackboneState.topic, RobotConfiguration.topic
_ESTIMATE, _QUALITY = WrenchEstimate.topic, EstimateQuality.topic
_TRUTH, _TIMING = SimTruthWrench.topic, CycleTiming.topic


class SampleCollector:
    """In-loop sink: keeps the newest sample and, while a window is open, accumulates it."""

    def __init__(self) -> None:
        self._open: dict[str, list[Any]] | None = None
        self._want = 0
        self._done: asyncio.Future[dict[str, list[Any]]] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._current: dict[str, Any] = {}
        self.samples = 0
        #: the actuator positions of the newest processed sample (``/backbone/state``)
        self.positions_m: Any = None
        #: (sample count, future) of the waits of :meth:`after`, resolved in publish
        self._waits: list[tuple[int, asyncio.Future[None]]] = []
        #: called when publish resolves a wait (the service's ``request_turn``: the waiting
        #: session acts after this sample, not a few later)
        self.on_wake: Callable[[], None] | None = None

    def after(self, n: int) -> asyncio.Future[None]:
        """A future resolved once ``n`` more samples have been published."""
        fut = asyncio.get_running_loop().create_future()
        if n <= 0:
            fut.set_result(None)
        else:
            self._waits.append((self.samples + n, fut))
        return fut

    def start(self, n: int) -> asyncio.Future[dict[str, list[Any]]]:
        self._loop = asyncio.get_running_loop()
        self._done = self._loop.create_future()
        self._open = {k: [] for k in ("pos", "counts", "forces", "w", "truth", "psi", "chi", "ok")}
        self._open["stamps"] = []
        self._want = n
        return self._done

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        cur = self._current
        if topic == _RAW:
            cur.clear()
            cur["counts"] = record["counts"]
        elif topic == _STATE:
            cur["pos"], cur["forces"] = record["position"], record["effort"]
            self.positions_m = record["position"]
        elif topic == _CONFIG:
            cur["psi"] = record["psi_rad"]
        elif topic == _ESTIMATE:
            cur["w"] = (*record["force_n"], *record["torque_nm"])
        elif topic == _QUALITY:
            cur["chi"], cur["ok"] = record["chi"], record["valid"]
        elif topic == _TRUTH:
            cur["truth"] = (*record["force_n"], *record["torque_nm"])
        elif topic == _TIMING:
            self.samples += 1
            if self._waits:
                self._wake()
            win = self._open
            if win is None or "w" not in cur:
                return
            for k in ("pos", "counts", "forces", "w", "psi", "chi", "ok"):
                win[k].append(cur[k])
            win["truth"].append(cur.get("truth"))
            win["stamps"].append(stamp_ns)
            if len(win["w"]) >= self._want and self._done is not None:
                self._open = None
                if not self._done.done():
                    self._done.set_result(win)
                    if self.on_wake is not None:
                        self.on_wake()

    def _wake(self) -> None:
        waits, due = [], self.samples
        for target, fut in self._waits:
            if fut.done():
                continue
            if target <= due:
                fut.set_result(None)
                if self.on_wake is not None:
                    self.on_wake()
            else:
                waits.append((target, fut))
        self._waits = waits

    def close(self) -> None:
        return None


class Session:
    """See the module doc. Use as ``async with Session(options) as session``."""

    def __init__(self, options: SessionOptions) -> None:
        o = self.options = options
        # the rig loads and checks everything before anything opens (daq.rig)
        # on real time, a simulated rig tolerates host stalls of up to 2 s (on the virtual
        # clock there are none to tolerate); an experiment does not pin the loop's CPU
        self.rig = Rig(RigOptions.of(o, sim_stall_tolerance_s=2.0, loop_cpu=None))
        self.simulated = self.rig.simulated
        if not self.simulated and not o.enable_motion:
            raise SafetyError(
                f"an experiment moves the robot: a real rig ({o.backend_url}) needs --enable-motion"
            )
        self.base_model = self.rig.base_model
        self.model = self.rig.model  # with the calibration's kinematic corrections
        self.scenario = self.rig.scenario
        self.backend: Backend | None = None
        self.service: AcquisitionService | None = None
        self._sinks: list[IdleTimeSink] = []
        self._collector = SampleCollector()
        #: the simulator's load-cell forces when the last sim_force_bias was taken
        self._bias_truth_n: np.ndarray | None = None
        self._task: asyncio.Task[Any] | None = None
        #: what the calibration check found when the session opened
        self.warnings: list[str] = []

    @property
    def calibration(self) -> Calibration:
        """The calibration in use (the board's range when there is no file, once open)."""
        return self.rig.calibration

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> Session:
        o = self.options
        rig = self.rig
        self.backend = await rig.open()
        self.warnings = rig.warnings
        try:
            if o.record_path is not None:
                rec = rig.recorder(o.record_path, o.run_params, o.attachments)
                # in the loop's idle time, as ``run`` records: a worker thread would take the
                # interpreter lock from the loop at every one of its system calls
                self._sinks.append(IdleTimeSink(rec, 50_000, name="mcap"))
            self.service = rig.service(
                [*self._sinks, self._collector],
                supervisor=Supervisor(
                    SupervisorConfig(stale_after_s=max(o.stale_after_s, 2.0 * self.simulated))
                ),
            )
            self._collector.on_wake = self.service.request_turn
            await self.backend.enable()
        except BaseException:
            await asyncio.to_thread(self._close_sinks)
            with contextlib.suppress(Exception):  # the error that stopped the open is raised
                await rig.close()
            raise
        self._task = asyncio.create_task(self.service.run(None))
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            if self.service is not None:
                self.service.stop()
            if self._task is not None:
                with contextlib.suppress(Exception):
                    await self._task
        finally:
            await asyncio.to_thread(self._close_sinks)
            if self.backend is not None:
                with contextlib.suppress(Exception):
                    await self.rig.close()

    def _close_sinks(self) -> None:
        for s in self._sinks:
            s.close(5.0)

    # ------------------------------------------------------------------ actions
    def _svc(self) -> AcquisitionService:
        if self.service is None or self._task is None:
            raise BackendStateError("the session is not open")
        if self._task.done():
            exc = self._task.exception()
            raise BackendStateError(f"the acquisition loop stopped ({exc or 'no error'})")
        return self.service

    async def move_to(self, psi: np.ndarray, duration_s: float | None = None) -> None:
        """A planned configuration move (the service's ``move_to``), then :meth:`wait_arrived`."""
        await self._svc().move_to(np.asarray(psi, float), duration_s)
        await self.wait_arrived()

    async def wait_arrived(self, tol_m: float = SETTLED_M, max_samples: int = 3000) -> None:
        """Wait until the samples show the actuators at their last setpoints.

        A move ends when its last setpoint is sent; the actuators follow a little later,
        and on a busy host the samples being processed can be older still. A window taken
        before this would average a robot still moving.
        """
        assert self.backend is not None
        target = self.backend.last_setpoints_m
        if target is None:
            return
        goal = np.asarray(target, float)
        waited = 0
        while waited < max_samples:
            # the positions of the samples the loop has processed, not the board's latest
            pos = self._collector.positions_m
            if pos is not None and float(np.max(np.abs(np.asarray(pos) - goal))) <= tol_m:
                return
            await self.wait_samples(5)
            waited += 5
        self.event("NOT_ARRIVED", f"actuators not within {tol_m * 1e6:.1f} um of the setpoints")

    async def wait_samples(self, n: int) -> None:
        """Let ``n`` samples pass (settling); returns when the loop has published the n-th
        (woken by it, not by polling: on the virtual clock a 5 ms poll let dozens more pass)."""
        self._svc()
        fut = self._collector.after(max(0, int(n)))
        try:
            while not fut.done():
                self._svc()
                await asyncio.wait([fut], timeout=0.05)
        finally:
            fut.cancel()  # a cancelled wait leaves nothing behind in the collector

    async def window(self, n: int) -> Window:
        """Means over the next ``n`` samples."""
        self._svc()
        fut = self._collector.start(max(1, int(n)))
        while not fut.done():
            self._svc()
            await asyncio.wait([fut], timeout=0.05)
        win = fut.result()
        w = np.array(win["w"], float)
        truths = [t for t in win["truth"] if t is not None]
        return Window(
            n=len(w),
            positions_m=np.mean(np.array(win["pos"], float), axis=0),
            counts=np.mean(np.array(win["counts"], float), axis=0),
            forces_n=np.mean(np.array(win["forces"], float), axis=0),
            wrench=w.mean(axis=0),
            wrench_std=w.std(axis=0, ddof=1) if len(w) > 1 else np.zeros(6),
            truth_wrench=np.mean(np.array(truths, float), axis=0) if truths else None,
            psi=np.mean(np.array(win["psi"], float), axis=0),
            chi=float(np.mean(win["chi"])),
            valid_fraction=float(np.mean(np.array(win["ok"], bool))),
            start_ns=int(win["stamps"][0]),
            end_ns=int(win["stamps"][-1]),
        )

    async def wait_steady(
        self, n: int = 50, tol_n: float = 0.004, timeout_samples: int = 20_000
    ) -> Window:
        """Windows of ``n`` samples until two in a row agree on every backbone force within
        ``tol_n`` (a swinging weight or a moving actuator settles); the last window."""
        prev = await self.window(n)
        used = n
        while used < timeout_samples:
            cur = await self.window(n)
            used += n
            if np.max(np.abs(cur.forces_n - prev.forces_n)) <= tol_n:
                return cur
            prev = cur
        self.event("NOT_STEADY", f"forces still changing after {used} samples", "warn")
        return prev

    def sim_force_bias(self, win: Window) -> np.ndarray | None:
        """Measured minus simulated load-cell forces (3n,) at a steady window (sim only)."""
        t = self.truth()
        if t is None or "tau_measured_n" not in t:
            return None
        self._bias_truth_n = np.asarray(t["tau_measured_n"], float)
        return win.forces_n - self._bias_truth_n

    async def wait_sim_follow(
        self, bias: np.ndarray | None, n: int = 25, timeout_samples: int = 20_000
    ) -> None:
        """Simulated rig: wait until the sample stream shows what the simulator's load cells
        read now (the board may run in another process, behind the truth), up to the
        board's gain error (1 %), the calibration's own gain deviation from the board's
        range (a fitted gain can be a few % off it) and 0.5 gram-force per channel."""
        if bias is None:
            return
        dev = self._gain_deviation()
        # a gain off by dev leaves dev x (the change since the bias was taken) on a channel
        at_bias = self._bias_truth_n
        used = 0
        while used < timeout_samples:
            win = await self.window(n)
            used += n
            t = self.truth()
            if t is None:
                return
            meas = np.asarray(t["tau_measured_n"], float)
            change = np.abs(meas if at_bias is None else meas - at_bias)
            tol = 5e-3 + 0.01 * np.abs(meas) + dev * np.maximum(np.abs(meas), change)
            if np.all(np.abs(win.forces_n - meas - bias) <= tol):
                return
        rate = 1.0
        if self.backend is not None and self.backend.config.rates is not None:
            rate = self.backend.config.rates.sample_rate_hz
        self.event(
            "SIM_LAG",
            f"samples do not follow the simulator after {used} samples "
            f"({used / rate:.1f} s of board time)",
            "warn",
        )

    def _gain_deviation(self) -> np.ndarray:
        """Per channel |gain x counts_per_n - 1|: how far the calibration's gains are from
        the range the board reports (0 where it reports none)."""
        gain = np.asarray(self.calibration.load_cells.gain_n_per_count, float)
        info = self.backend.device_info if self.backend is not None else None
        if info is None:
            return np.zeros_like(gain)
        return np.abs(gain * float(info.counts_per_n) - 1.0)

    def event(self, code: str, text: str, level: str = "info") -> None:
        """Publish an ``/events`` record (recorded with the run)."""
        svc = self._svc()
        record = Event(level, code, text)
        stamp = svc.time_ns()  # the recording's time base, as the service's own events
        for s in self._sinks:
            s.publish(Event.topic, stamp, record)

    def set_loads(self, tables: Sequence[Mapping[str, Any]]) -> None:
        """Replace the simulated rig's external loads (``[[load]]`` tables), now."""
        sim = self.rig.simulator if self.backend is not None else None
        if sim is None:
            raise BackendStateError("loads can only be set on a simulated rig")
        sim.set_loads(tables)

    def truth(self) -> Mapping[str, Any] | None:
        """The simulator's ground truth (None on a real rig)."""
        sim = self.rig.simulator if self.backend is not None else None
        return None if sim is None else sim.truth()
