"""The acquisition service: an asyncio loop paced by the device's own sample stream.

Each sample (1 kHz by default): counts -> forces (the backend's calibration) -> psi from
the actuator positions -> wrench estimate with validity and the eq. (22) bound (the pure
:class:`~continuum_wrench.daq.pipeline.Estimator`, the same one replay uses) ->
supervision -> motion setpoint (if a move is active and nothing holds) -> publish to the
sinks. Sinks sit behind bounded queues (``continuum_wrench.logging``) so a slow or failing
sink never delays the loop: ``QueuedSink`` in a thread of its own, or ``IdleTimeSink``, which
the loop gives a slice of its time after each cycle's estimate is published (the recorder and
the view in ``continuum-wrench run``: a busy worker thread would fight the loop for the
interpreter lock).

Timing per cycle: latency = clock when the estimate was published - the sample's arrival
stamp (the backend stamps a sample once, when it is complete).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import sys
import time
from array import array
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from continuum_wrench.actuation.backend import Backend
from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.messages import DeviceState
from continuum_wrench.actuation.units import Calibration
from continuum_wrench.constants import G0
from continuum_wrench.daq.control import EVENT_LEVELS, ControlInput, Controller, ControlOutput
from continuum_wrench.daq.motion import Trajectory, plan_move
from continuum_wrench.daq.pipeline import CycleEstimate, Estimator, estimate_records
from continuum_wrench.daq.sample_clock import SampleClock, wall_offset_ns
from continuum_wrench.daq.supervisor import Level, Supervisor, SupervisorEvent
from continuum_wrench.errors import (
    BackendError,
    CommandError,
    ContinuumWrenchError,
    DeviceFaultError,
    DisconnectedError,
    HeartbeatTimeoutError,
    InputError,
    MotionAbortedError,
    SafetyError,
)
from continuum_wrench.logging.sinks import Sink
from continuum_wrench.logging.topics import (
    FRAME_ID,
    WRENCH_FRAME_ID,
    BackboneState,
    CycleTiming,
    Event,
    LoadCellRaw,
    LoadCellTare,
    RobotMarkers,
    RobotShape,
    SimTruthWrench,
    Tf,
    TfStatic,
    rotation_to_quaternion_xyzw,
)

__all__ = [
    "BACKLOG_CYCLES_PER_YIELD",
    "DISK_DRAW_RADIUS_FACTOR",
    "MARKERS_EVERY_SHAPES",
    "PROBE_LENGTH_M",
    "SINK_BACKLOG_RECORDS",
    "SINK_KEEP_UP_RECORDS",
    "SINK_SLICE_S",
    "AcquisitionService",
    "RunStats",
    "Sink",
    "backbone_names",
    "configuration_names",
    "tty_status",
]

#: time given to each in-loop sink after a cycle: when no sample waits, or, while samples
#: wait, only to a sink with more than SINK_BACKLOG_RECORDS queued. The recorder needs about
#: 60 us per 1 kHz cycle, so it keeps up with room to spare; measured on the 2-core VM with
#: recording and view (12 s runs, 3 each): 120 us gave a wire-to-estimate p99 of 3.1-3.4 ms,
#: 300 us 3.6-4.5 ms (a sample that arrives during the slice waits for its end)
SINK_SLICE_S = 120e-6
#: while samples wait, in-loop sinks run only once this many records are queued for them,
#: and then only for as many records as arrived since their last turn (at most
#: SINK_KEEP_UP_RECORDS): the queue stops growing. Without that floor a loop that stayed
#: behind for seconds on a slow VM let the recorder's queue fill (10,238 records dropped
#: in one 60 s run)
SINK_BACKLOG_RECORDS = 2000
SINK_KEEP_UP_RECORDS = 64
#: while samples wait, the loop yields to the other tasks once per this many cycles, not
#: after every one (a loop iteration per sample slows the catch-up after a stall; measured:
#: wire-to-estimate p99 3.1-3.7 ms against 3.4-4.3 ms when yielding after every cycle)
BACKLOG_CYCLES_PER_YIELD = 4
#: the cyclic collector runs in the loop's idle time during a run, never inside a cycle:
#: measured (10 s run, recording and view, loaded 2-core VM) its automatic passes came
#: 2.6 times per 1000 samples at 210 us CPU median (3 ms max) for the youngest generation
#: and 4.3 ms for the middle one, each inside whichever cycle allocated past the threshold.
#: The loop collects once the youngest generation holds the interpreter's threshold (when
#: no sample waits; at GC_BACKLOG_FACTOR times it while samples wait), the older
#: generations on the interpreter's own counts, a full pass only GC_FULL_FACTOR times as
#: rarely as the interpreter's count asks (what the set-up built is frozen: rig policy)
GC_BACKLOG_FACTOR = 20
GC_FULL_FACTOR = 10
#: a cycle that woke a waiter (``after_samples``, ``request_turn``) then yields this many
#: times, so that the woken coroutine acts before the next sample: a future's waiter wakes
#: two ready-queue passes after ``set_result`` (its callback, then its task), and asyncio
#: runs ready callbacks in order, so the coroutine acts after the same sample on every run
TURN_YIELDS = 4
#: the probe's length along the last end disk's axis (the ``probe_tip`` frame), m: the
#: simulated scenarios' default probe
PROBE_LENGTH_M = 0.025
#: the 3D view draws the spacer disks at this multiple of the backbones' pitch radius
DISK_DRAW_RADIUS_FACTOR = 1.5
#: /robot/markers goes with every this-many /tf (5 Hz at 1 kHz: its generic encoding costs
#: about 0.7 ms, which the loop's idle time pays)
MARKERS_EVERY_SHAPES = 4


def backbone_names(n_segments: int) -> list[str]:
    """``s1b1 .. s<n>b3``: segment and backbone, as in /backbone/state."""
    return [f"s{t + 1}b{i + 1}" for t in range(n_segments) for i in range(3)]


def configuration_names(n_segments: int) -> list[str]:
    return [name for t in range(n_segments) for name in (f"theta{t + 1}L", f"delta{t + 1}")]


@dataclass
class RunStats:
    """Summary of a run (``--stats-json``)."""

    samples: int = 0
    gaps: int = 0
    lost_samples: int = 0
    faults: int = 0
    events: int = 0
    started_ns: int = 0
    stopped_ns: int = 0
    cpu_s: float = 0.0
    latencies_ns: array = field(default_factory=lambda: array("q"))
    #: estimate published - the sample's last frame at the host (links that stamp frames)
    wire_latencies_ns: array = field(default_factory=lambda: array("q"))
    sink_drops: int = 0
    sink_errors: int = 0
    holding: bool = False
    hold_reasons: list[str] = field(default_factory=list)
    loop_cpu: int | None = None  # the CPU the loop thread was pinned to (runner), or None
    #: how the samples' stamps were tied to the system clock (SampleClockQuality.as_dict)
    sample_clock: dict[str, Any] | None = None

    def summary(self) -> dict[str, Any]:
        wall = max((self.stopped_ns - self.started_ns) * 1e-9, 1e-9)
        return {
            "samples": self.samples,
            "gaps": self.gaps,
            "lost_samples": self.lost_samples,
            "faults": self.faults,
            "events": self.events,
            "duration_s": wall,
            "rate_hz": self.samples / wall,
            "latency_us": _percentiles_us(self.latencies_ns),
            # from the link's receive time of the sample's last frame (CAN: the kernel's),
            # so it includes the wait before the loop read it; absent on a link without
            "wire_latency_us": (
                _percentiles_us(self.wire_latencies_ns) if self.wire_latencies_ns else None
            ),
            "cpu_s": self.cpu_s,
            "cpu_fraction": self.cpu_s / wall,
            "sink_drops": self.sink_drops,
            "sink_errors": self.sink_errors,
            "holding": self.holding,
            "hold_reasons": self.hold_reasons,
            "loop_cpu": self.loop_cpu,
            "sample_clock": self.sample_clock,
        }


def _percentiles_us(values_ns: array) -> dict[str, float]:
    lat = np.frombuffer(values_ns, dtype=np.int64) / 1e3 if values_ns else np.zeros(0)
    pct = (lambda q: float(np.percentile(lat, q))) if lat.size else (lambda q: math.nan)
    return {
        "p50": pct(50),
        "p99": pct(99),
        "max": pct(100),
        "mean": float(lat.mean()) if lat.size else math.nan,
    }


class AcquisitionService:
    """Compose a backend, the estimator, the supervisor and the sinks (DESIGN.md)."""

    def __init__(
        self,
        backend: Backend,
        model: Any,
        sinks: Sequence[Sink] = (),
        *,
        supervisor: Supervisor | None = None,
        clock_ns: Callable[[], int] | None = None,
        truth: Callable[[], Mapping[str, Any] | None] | None = None,
        shape_every: int = 50,
        status: Callable[[str], None] | None = None,
        status_period_s: float = 0.5,
        probe_length_m: float = PROBE_LENGTH_M,
        estimator: Callable[[Any, Any], CycleEstimate] | None = None,
    ) -> None:
        self.backend = backend
        #: the probe along the last end disk's axis (/tf_static's ``probe_tip``), m
        self.probe_length_m = float(probe_length_m)
        self.model = model
        #: the per-sample estimator (default the paper's, ``pipeline.Estimator``)
        self.estimator = Estimator(model) if estimator is None else estimator
        self.sinks = list(sinks)
        #: sinks that work in the loop's own time, after each cycle (``IdleTimeSink``)
        self._idle_sinks = [s for s in self.sinks if callable(getattr(s, "run_pending", None))]
        #: topic -> the publish methods of the sinks that take it (``_route``)
        self._routes: dict[str, tuple[Callable[[str, int, Any], None], ...]] = {}
        self.supervisor = supervisor or Supervisor()
        #: the link's clock by default: monotonic, or a simulated board's virtual time
        self.clock: Callable[[], int] = clock_ns or getattr(backend, "clock_ns", time.monotonic_ns)
        #: system clock - the link's clock: what turns the link's times (arrivals, events)
        #: into the recording's time base (docs/logging.md, "Time")
        self.wall_offset_ns = wall_offset_ns(self.clock)
        #: the per-sample stamps (made at the first sample, when the link's rate is known)
        self.sample_clock: SampleClock | None = None
        self.truth = truth
        self._truth_seen: Any = None  # the truth mapping _truth_record was made from
        self._truth_record: Any = None
        self.shape_every = max(1, shape_every)
        self.status = status
        self.status_period_ns = int(status_period_s * 1e9)
        self.stats = RunStats()
        self.last: CycleEstimate | None = None
        self._stop = asyncio.Event()
        self._names = backbone_names(model.n_segments)
        self._cfg_names = configuration_names(model.n_segments)
        self._trajectory: Trajectory | None = None
        self._traj_t0 = 0
        self._move_done: asyncio.Future[None] | None = None
        self._last_status_ns = 0
        self._status_count = 0
        self._controller: Controller | None = None
        self._shape_key = b""
        self._shape: tuple[Any, Any, Any] = (None, None, None)
        self._tf = Tf(())
        self._sample_waiters: list[tuple[int, asyncio.Future[None]]] = []
        #: (board time ns, future): woken by the first sample of that board time or later
        #: (a settle counted on the board's clock: ``disable_motion``)
        self._board_waiters: list[tuple[int, asyncio.Future[None]]] = []
        self._turn = False  # a waiter woke in this cycle (request_turn)
        self._sample_stamp_last = 0
        self._board_ns_last = -1  # the last processed sample's stamp_ns (the link's clock)
        self._motion_active = False
        self.supervisor.stuck_window = backend.config.stuck_window
        self._running = False
        self._tare_acc: np.ndarray | None = None  # counts summed while a tare runs
        self._tare_n = 0
        self._tare_taken = 0
        self._tare_first_seq = 0
        self._tare_in_pose = False
        self._tare_done: asyncio.Future[Calibration] | None = None
        from threadpoolctl import ThreadpoolController

        # the scan of the loaded BLAS/OpenMP libraries takes 10 ms quiet and over 30 ms on a
        # loaded machine: done here, before motion can be enabled, not as the loop starts
        self._threadpools = ThreadpoolController()

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Ask the loop to finish (signal handlers call this)."""
        self._stop.set()

    def attach_controller(self, controller: Controller | None) -> None:
        """Call ``controller.step`` every cycle (``daq.control``); None detaches it."""
        self._controller = controller
        self._motion_active = False

    async def move_to(
        self, psi: np.ndarray, duration_s: float | None = None, speed_m_s: float | None = None
    ) -> None:
        """Move to configuration ``psi`` along a smooth trajectory; returns at the end.

        ``duration_s`` or ``speed_m_s`` (peak actuator speed); the goal must be within the
        bend limits and the path within the actuator windows (``daq.motion.plan_move``).
        Needs motion enabled (``backend.enable()``); refused while the supervisor holds
        and while a tare runs.
        """
        if self.supervisor.holding:
            raise SafetyError(f"motion is held ({', '.join(self.supervisor.reasons)}); reset first")
        if self._tare_acc is not None:
            raise SafetyError("a tare is running: move after it")
        if self.backend.state is not LifecycleState.ENABLED:
            raise SafetyError("motion is not enabled: call backend.enable() first")
        # from the last accepted setpoints: the measured positions lag them, and a step
        # from one to the other at the start would break the velocity/acceleration limits
        last = getattr(self.backend, "last_setpoints_m", None)
        start_q = np.array(
            last or self.backend.device.positions_m or (0.0,) * self.model.n_joints, dtype=float
        )
        start = self.estimator(start_q, np.zeros(self.model.n_joints)).psi  # cached psi
        limits = self.backend.config.limits
        assert limits is not None
        offset = start_q - self.model.joint_values(start)
        traj = plan_move(
            self.model,
            start,
            psi,
            limits.velocity_max_m_s,
            limits.acceleration_max_m_s2,
            duration_s,
            speed_m_s=speed_m_s,
            position_limits=limits,
            q_offset=offset,
        )
        if np.any(offset):
            traj = replace(traj, q_offset=offset)
        loop = asyncio.get_running_loop()
        self._move_done = loop.create_future()
        self._trajectory = traj
        self._traj_t0 = self.clock()
        self._publish_event(
            self.supervisor.info(
                self._traj_t0,
                "MOVE",
                f"move to psi = {np.degrees(psi).round(2).tolist()} deg in {traj.duration_s:.2f} s",
            )
        )
        await self._move_done

    async def tare(self, n_samples: int = 200, *, in_pose: bool = False) -> Calibration:
        """Re-zero the load cells on the next ``n_samples`` samples the loop reads.

        The mean counts of those samples read 0 N from then on (the backend's calibration
        gets a new ``tare_n``; the robot must be unloaded and at rest); ``in_pose``: they
        read the forces that hold the current pose with no wrench (eq. 13), so the wrench
        estimated there reads zero, as an F/T sensor tared in place. Published as a
        ``TARE`` event with the mean counts and the old and new ``tare_n``, and as a
        /loadcell/tare record (which replay applies). A tare is what
        clears a stuck load cell's latch (``LOAD_CELL_STUCK``); the hold then needs a
        reset, as every hold. Refused (SafetyError) while a planned move runs, while
        another tare runs, while motion is enabled or when the loop is not running (and
        ``enable`` of teleop waits for its end: ``taring``), and it fails, changing nothing,
        if a channel is stuck or saturated in the window. Returns the new calibration.
        """
        if n_samples < 1:
            raise InputError(f"a tare needs at least 1 sample, got {n_samples}")
        if not self._running:
            raise SafetyError("cannot tare: the acquisition loop is not running")
        if self._trajectory is not None:
            raise SafetyError("cannot tare during a move: wait for its end")
        if self._tare_acc is not None:
            raise SafetyError("a tare is already running")
        if self.backend.state is LifecycleState.ENABLED:
            # a controller could move the robot while its cells are zeroed (a biased zero
            # for the force limits): a tare needs motion disabled, and enable waits for it
            raise SafetyError("cannot tare while motion is enabled: disable motion first")
        self._tare_acc = np.zeros(self.backend.n_channels)
        self._tare_n, self._tare_taken = int(n_samples), 0
        self._tare_in_pose = bool(in_pose)
        self._tare_done = asyncio.get_running_loop().create_future()
        try:
            return await self._tare_done
        except asyncio.CancelledError:  # nobody waits for it: it changes nothing
            self._end_tare()
            raise

    def request_turn(self) -> None:
        """Let the coroutines this cycle woke act before the next sample is processed (a
        sink that resolves a caller's wait calls it): what a session does after "n
        samples" then happens after sample n on a quiet and on a busy machine alike (on a
        virtual clock, a run repeats sample for sample). Costs TURN_YIELDS loop passes."""
        self._turn = True

    async def after_samples(self, n: int) -> None:
        """Return once the loop has processed ``n`` more samples (sample time, not wall
        time: on a simulated board's virtual clock as many as on real time)."""
        if n < 0:
            raise InputError(f"after_samples needs n >= 0, got {n}")
        if not self._running:
            raise SafetyError("cannot wait for samples: the acquisition loop is not running")
        fut = asyncio.get_running_loop().create_future()
        self._sample_waiters.append((self.stats.samples + int(n), fut))
        await fut

    @property
    def taring(self) -> bool:
        """True while a tare takes its samples (motion must not be enabled meanwhile)."""
        return self._tare_acc is not None

    def _tare_step(self, sample: Any) -> list[SupervisorEvent]:
        """One sample of a running tare; at its end the new calibration and the events."""
        acc, fut = self._tare_acc, self._tare_done
        assert acc is not None and fut is not None
        bad = sample.stuck_channels or sample.saturated_channels
        if bad:
            self._end_tare()
            what = "stuck" if sample.stuck_channels else "saturated"
            err = SafetyError(f"tare failed: load cell(s) {list(bad)} {what} (seq {sample.seq})")
            if not fut.done():
                fut.set_exception(err)
            return [SupervisorEvent(self.clock(), Level.WARNING, "TARE_FAILED", str(err))]
        if self._tare_taken == 0:
            self._tare_first_seq = sample.seq
        acc += sample.counts
        self._tare_taken += 1
        if self._tare_taken < self._tare_n:
            return []
        mean = acc / self._tare_n
        n = self._tare_n
        self._end_tare()
        backend = self.backend
        old = backend.calibration
        expected = np.zeros(len(mean))
        try:
            if self._tare_in_pose:  # the forces that hold this pose with no wrench (eq. 13)
                psi = self.last.psi if self.last is not None else None
                if psi is None:
                    raise SafetyError("tare in pose: no configuration estimated yet")
                expected = np.asarray(self.model.backbone_forces(psi, np.zeros(6)), float)
            lc = old.load_cells.tared(mean, expected)
        except ContinuumWrenchError as exc:
            if not fut.done():
                fut.set_exception(exc)
            return [SupervisorEvent(self.clock(), Level.WARNING, "TARE_FAILED", str(exc))]
        backend.use_load_cells(lc)  # the samples queued unread are converted anew too
        self._publish(
            LoadCellTare.topic,
            self._sample_stamp_last,
            LoadCellTare(mean.tolist(), expected.tolist(), list(lc.tare_n)),
        )
        now = self.clock()
        was = np.round(old.load_cells.tare_n, 6).tolist()
        out = [
            self.supervisor.info(
                now,
                "TARE",
                f"load cells re-zeroed on {n} samples (seq {self._tare_first_seq}..{sample.seq})"
                f": mean counts {np.round(mean, 2).tolist()}, "
                f"tare_n {np.round(lc.tare_n, 6).tolist()} N (was {was} N)"
                + (
                    f", in the pose (expected {np.round(expected, 6).tolist()} N)"
                    if self._tare_in_pose
                    else ""
                ),
            )
        ]
        cleared = self.supervisor.tared(now)
        if cleared is not None:
            out.append(cleared)
        if not fut.done():
            fut.set_result(backend.calibration)
            self._turn = True
        return out

    def _wake(
        self, waiters: list[tuple[int, asyncio.Future[None]]], now: int
    ) -> list[tuple[int, asyncio.Future[None]]]:
        """Wake the waiters whose target ``now`` has reached (a sample count, or a board
        time); the others, still waiting, are returned."""
        keep = []
        for target, fut in waiters:
            if fut.done():
                continue
            if now >= target:
                fut.set_result(None)
                self._turn = True
            else:
                keep.append((target, fut))
        return keep

    def _end_tare(self) -> None:
        self._tare_acc = None
        self._tare_taken = 0

    # ------------------------------------------------------------------ the loop
    async def run(self, duration_s: float | None = None) -> RunStats:
        """Read, estimate, supervise and publish until stopped or ``duration_s`` elapsed.

        BLAS/LAPACK run single-threaded inside the loop: the estimator's small matrices
        gain nothing from a thread pool, and its spinning threads steal the core from the
        device and sink threads (measured: a 6x6 SVD went from 8 us to 650 us).
        """
        # the libraries were scanned when the service was built (``_threadpools``): here the
        # limit costs a fraction of a millisecond, with motion possibly enabled already
        with self._threadpools.limit(limits=1):
            return await self._run(duration_s)

    async def _run(self, duration_s: float | None) -> RunStats:
        st = self.stats
        cpu0 = time.process_time()
        st.started_ns = self.clock()
        deadline = st.started_ns + int(duration_s * 1e9) if duration_s else None
        self._publish_event(
            self.supervisor.info(
                st.started_ns, "START", f"acquisition started on {self.backend.url}"
            )
        )
        since_yield = 0
        self._running = True
        collector_on = gc.isenabled()
        gc.disable()  # collected in the loop's idle time (_collect_garbage)
        try:
            while not self._stop.is_set():
                if deadline is not None and self.clock() >= deadline:
                    break
                try:
                    sample = await self.backend.read_sample()
                except DisconnectedError as exc:
                    self._fault("DISCONNECTED", str(exc))
                    break
                except (DeviceFaultError, HeartbeatTimeoutError) as exc:
                    self._fault("DEVICE_FAULT", str(exc))
                    await self._hold_motion()
                    if self._idle_sinks:  # the event is written now, not at the next sample
                        self._run_idle_sinks()
                    continue
                except BackendError as exc:
                    self._fault("BACKEND_ERROR", str(exc))
                    break
                await self._cycle(sample)
                if self._idle_sinks:
                    self._run_idle_sinks()
                if self._turn:
                    self._turn = False
                    for _ in range(TURN_YIELDS):
                        await asyncio.sleep(0)
                # a backlog of queued samples must not starve the other tasks (heartbeat,
                # receive, the caller's moves): while samples wait, yield every few cycles
                # (a loop iteration per sample slows the catch-up); with none waiting, the
                # next read waits, and so yields, by itself (a sleep(0) here cost one more
                # loop iteration per sample)
                since_yield += 1
                if collector_on:
                    self._collect_garbage()
                if since_yield >= BACKLOG_CYCLES_PER_YIELD and self.backend.pending_samples:
                    since_yield = 0
                    await asyncio.sleep(0)
                elif not self.backend.pending_samples:
                    since_yield = 0
        finally:
            if collector_on:
                gc.enable()
            self._running = False
            await self._hold_motion()
            st.stopped_ns = self.clock()
            st.cpu_s = time.process_time() - cpu0
            if self.sample_clock is not None:
                st.sample_clock = {
                    **self.sample_clock.quality().as_dict(),
                    "link_clock": str(getattr(self.backend, "clock", "real")),
                }
            self._publish_event(self.supervisor.info(st.stopped_ns, "STOP", "acquisition stopped"))
            if self._move_done is not None and not self._move_done.done():
                self._move_done.set_exception(SafetyError("the loop stopped during a move"))
            if self._tare_done is not None and not self._tare_done.done():
                self._end_tare()
                self._tare_done.set_exception(SafetyError("the loop stopped during a tare"))
            for _target, fut in [*self._sample_waiters, *self._board_waiters]:
                if not fut.done():
                    fut.set_exception(SafetyError("the loop stopped before those samples"))
            self._sample_waiters = []
            self._board_waiters = []
            st.holding = self.supervisor.holding
            st.hold_reasons = list(self.supervisor.reasons)
        return st

    def _collect_garbage(self) -> None:
        """The collector's pass that the interpreter would have made by now, in idle time
        (see GC_BACKLOG_FACTOR): the generation by the interpreter's counts, a full pass
        GC_FULL_FACTOR times as rarely."""
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = gc.get_threshold()
        if t0 <= 0 or c0 < t0:
            return
        if c0 < GC_BACKLOG_FACTOR * t0 and self.backend.pending_samples:
            return  # a sample waits: later
        gen = 0
        if c1 >= t1:
            gen = 2 if c2 >= t2 * GC_FULL_FACTOR else 1
        gc.collect(gen)

    def _frames(self, ends: Any, rots: Any) -> Tf:
        """base -> each end disk (``disk_1`` ...) and base -> ``wrench_point`` (the moment
        point with the base's axes: the frame of the wrench topics)."""
        out: list[Any] = []
        for k, (p, r) in enumerate(zip(ends, rots, strict=True)):
            out.append((FRAME_ID, f"disk_{k + 1}", p.tolist(), rotation_to_quaternion_xyzw(r)))
        out.append((FRAME_ID, WRENCH_FRAME_ID, np.asarray(ends[-1]).tolist(), [0.0, 0.0, 0.0, 1.0]))
        return Tf(tuple(out))

    def _tf_static(self) -> TfStatic:
        """The last end disk -> ``probe_tip``, ``probe_length_m`` along its axis."""
        last = f"disk_{self.model.n_segments}"
        tip = ("probe_tip", [0.0, 0.0, self.probe_length_m], [0.0, 0.0, 0.0, 1.0])
        return TfStatic(((last, *tip),))

    def time_ns(self) -> int:
        """Now on the recording's time base: the system clock (ns since the epoch)."""
        return self.clock() + self.wall_offset_ns

    def _sample_stamp(self, sample: Any) -> int:
        """The sample's own time (its device sample time, mapped to the system clock)."""
        sc = self.sample_clock
        if sc is None:
            rates = self.backend.config.rates
            rate = rates.sample_rate_hz if rates is not None else 1000.0
            sc = self.sample_clock = SampleClock(round(1e9 / rate), wall_offset=self.wall_offset_ns)
        return sc.stamp(sample.seq, sample.stamp_ns)

    async def _cycle(self, sample: Any) -> None:
        st = self.stats
        st.samples += 1
        stamp = self._sample_stamp_last = self._sample_stamp(sample)
        self._board_ns_last = sample.stamp_ns
        if self._sample_waiters:
            self._sample_waiters = self._wake(self._sample_waiters, st.samples)
        if self._board_waiters:
            self._board_waiters = self._wake(self._board_waiters, sample.stamp_ns)
        if sample.lost:
            st.gaps += 1
            st.lost_samples += sample.lost
        positions = np.asarray(
            getattr(sample, "positions_m", None)
            or self.backend.device.positions_m
            or (0.0,) * self.model.n_joints,
            dtype=np.float64,
        )
        est = self.estimator(positions, sample.forces_n)
        sup = self.supervisor
        events = sup.observe_sample(
            sample.stamp_ns,
            sample.seq,
            sample.lost,
            est.valid,
            sample.saturated_channels,
            # planned moves do not use the estimate (a move out of a singular pose must stay
            # possible); motion that feeds back the wrench (teleoperation) will set this
            motion_active=self._motion_active,
            stuck_channels=sample.stuck_channels,
            # the loop's clock before any setpoint of this cycle, for the overrun rule; not
            # for the samples queued before the loop started (no loop was behind them)
            now_ns=self.clock() if sample.stamp_ns >= st.started_ns else None,
        )
        if not sup.sensors_ok and est.valid:
            # a stuck (latched until re-tare) or saturated load cell: the estimate is
            # published, and given to the controller, as invalid
            est = replace(est, valid=False)
        self.last = est
        if events and sup.holding:
            await self._hold_motion()
        if self._tare_acc is not None:
            events.extend(self._tare_step(sample))
        if self._trajectory is not None:
            await self._motion_step()
        elif self._controller is not None:
            await self._control_step(sample, positions, est, stamp)
        pub = self._publish
        pub(LoadCellRaw.topic, stamp, LoadCellRaw(sample.seq, sample.counts, sample.status))
        pub(BackboneState.topic, stamp, BackboneState(self._names, positions, sample.forces_n))
        for record in estimate_records(est, self._cfg_names):
            pub(record.topic, stamp, record)
        if self.truth is not None:
            truth = self.truth()
            if truth is not None and "wrench" in truth:
                if truth is not self._truth_seen:  # the board's truth changed: a new record
                    w = np.asarray(truth["wrench"], dtype=float)
                    self._truth_seen, self._truth_record = truth, SimTruthWrench(w[:3], w[3:])
                pub(SimTruthWrench.topic, stamp, self._truth_record)
        if st.samples == 1:
            pub(TfStatic.topic, stamp, self._tf_static())
        for ev in events:
            self._publish_event(ev)
        done = self.clock()
        st.latencies_ns.append(done - sample.stamp_ns)
        wire = sample.wire_ns
        if wire is not None:
            st.wire_latencies_ns.append(done - wire)
        # arrival and publication on the link's clock (monotonic): the latency's terms
        pub(CycleTiming.topic, stamp, CycleTiming(sample.stamp_ns, done, sample.seq))
        # the 3D view's records after the latency's end: the shape (about 0.4 ms for a robot
        # that moved) is no part of the estimate
        if st.samples % self.shape_every == 1:
            key = est.psi.tobytes()
            if key != self._shape_key:  # the robot at rest keeps its shape
                rots, ends = self.model.disk_frames(est.psi)
                self._shape = (self.model.backbone_curve(est.psi, 12), ends, rots)
                self._tf = self._frames(ends, rots)
                self._shape_key = key
            points, ends, rots = self._shape
            pub(
                RobotShape.topic,
                stamp,
                RobotShape(
                    points,
                    disk_positions=ends,
                    disk_rotations=rots,
                    force_n=est.force_n,
                    torque_nm=est.torque_nm,
                ),
            )
            pub(Tf.topic, stamp, self._tf)
            if st.samples % (MARKERS_EVERY_SHAPES * self.shape_every) == 1:
                # the MarkerArray is encoded generically (~0.7 ms): a few times a second
                radius = DISK_DRAW_RADIUS_FACTOR * self.model.pitch_radius_m
                markers = RobotMarkers(points, ends, rots, radius, est.force_n)
                pub(RobotMarkers.topic, stamp, markers)
        if self.status is not None and done - self._last_status_ns >= self.status_period_ns:
            self._status_line(done)

    def _why_stopped(self) -> str:
        """What stopped motion, for the one line a failed move reports."""
        held = ", ".join(self.supervisor.reasons)
        if held:
            return f"motion held ({held})"
        b = self.backend
        fault = b.device.last_fault
        if b.state is LifecycleState.FAULT and fault is not None:
            where = "" if fault.actuator == 255 else f" on actuator {fault.actuator}"
            return f"the board faulted ({fault.fault.name}{where})"
        return f"motion disabled (backend {b.state.name})"

    async def _motion_step(self) -> None:
        traj = self._trajectory
        assert traj is not None
        now = self.clock()
        t = (now - self._traj_t0) * 1e-9
        if self.supervisor.holding or self.backend.state is not LifecycleState.ENABLED:
            self._finish_move(MotionAbortedError(f"move aborted: {self._why_stopped()}"))
            return
        try:
            # the command time is the trajectory time: the limits see the planned rates;
            # between the link's setpoint slots the trajectory (checked when planned) waits,
            # and its goal is sent whatever the slot
            done = traj.done(t)
            if done or self.backend.setpoint_due(now):
                await self.backend.write_setpoints(traj.setpoints_at(t), t_ns=now, final=done)
        except (CommandError, BackendError) as exc:
            self._fault("SETPOINT_REFUSED", str(exc))
            await self._hold_motion()
            self._finish_move(SafetyError(f"move aborted: {exc}"))
            return
        if traj.done(t):
            self._finish_move(None)

    async def _control_step(
        self, sample: Any, positions: np.ndarray, est: CycleEstimate, stamp: int
    ) -> None:
        assert self._controller is not None
        inp = ControlInput(
            now_ns=self.clock(),
            stamp_ns=sample.stamp_ns,
            seq=sample.seq,
            positions_m=positions,
            forces_n=np.asarray(sample.forces_n, dtype=np.float64),
            estimate=est,
            holding=self.supervisor.holding,
            enabled=self.backend.state is LifecycleState.ENABLED,
        )
        try:
            out = self._controller.step(inp)
        except Exception as exc:  # a controller bug must not take the loop down: hold
            out = ControlOutput(fault=("CONTROLLER_ERROR", f"{type(exc).__name__}: {exc}"))
        self._motion_active = bool(out.motion_active)
        for level, code, text in out.events:
            lvl = Level(level) if level in EVENT_LEVELS else Level.WARNING
            self._publish_event(SupervisorEvent(inp.now_ns, lvl, code, text))
        for topic, record in out.records:
            self._publish(topic, stamp, record)
        if out.fault is not None:
            self._fault(*out.fault)
            await self._hold_motion()
            return
        if out.setpoints_m is None or self.supervisor.holding or not inp.enabled:
            return
        try:
            await self.backend.write_setpoints(out.setpoints_m, t_ns=inp.now_ns)
        except (CommandError, BackendError) as exc:
            self._fault("SETPOINT_REFUSED", str(exc))
            await self._hold_motion()

    def _finish_move(self, error: Exception | None) -> None:
        self._trajectory = None
        fut = self._move_done
        if fut is not None and not fut.done():
            if error is None:
                fut.set_result(None)
            else:
                fut.set_exception(error)
            self._turn = True  # the mover acts after this sample (request_turn)

    # ------------------------------------------------------------------ public control
    @property
    def holding(self) -> bool:
        """Whether the supervisor holds motion (a fault or an operator hold)."""
        return self.supervisor.holding

    @property
    def hold_reasons(self) -> list[str]:
        """The codes of the events that hold motion (empty when not holding)."""
        return list(self.supervisor.reasons)

    def report(self, code: str, text: str) -> None:
        """Publish an informational event on ``/events`` (it does not hold)."""
        self._publish_event(self.supervisor.info(self.clock(), code, text))

    def fault(self, code: str, text: str) -> None:
        """Report a fault: an ERROR event on ``/events`` that holds motion until reset."""
        self._fault(code, text)

    def reset(self) -> str:
        """The operator's reset: clears the hold (a stuck cell stays latched until a re-tare).

        Returns the event's text. Nothing else clears a hold: no fault resumes by itself.
        """
        ev = self.supervisor.reset(self.clock())
        self._publish_event(ev)
        return ev.text

    async def disable_motion(self, settle_samples: int = 0) -> None:
        """Disable motion on the board (the safe state a hold leads to); idempotent.

        ``settle_samples`` > 0: then return once the loop has processed that many more
        samples (the robot settles in the pose with the lead screws holding), counted from
        the board's last report of its state (``backend.device_state_tick``: the disable,
        or without one the DISABLED it reported when the link opened) on a virtual clock,
        where that sample has not been processed yet: the host's receive side runs ahead of
        the loop by a number of ticks that depends on the machine's load, and so does when
        this coroutine resumes; so a run repeats sample for sample. Else (a real clock, a
        report the loop has passed) counted from now. Raises SafetyError when the loop is
        not running or the board does not report motion disabled (a DISABLE that got no
        answer: nothing may settle or tare while the board may still track setpoints).
        """
        if settle_samples < 0:
            raise InputError(f"settle_samples must be >= 0, got {settle_samples}")
        await self._hold_motion()
        if not settle_samples:
            return
        if not self._running:
            raise SafetyError("cannot settle: the acquisition loop is not running")
        backend = self.backend
        state = backend.device.state
        if state not in (DeviceState.DISABLED, DeviceState.FAULT):
            name = "nothing" if state is None else state.name
            raise SafetyError(f"motion not disabled: the board still reports {name}")
        ls, tick = backend.lockstep, backend.device_state_tick
        if ls is not None and tick is not None:
            target = ls.origin_ns + (tick + settle_samples) * ls.period_ns
            if target > self._board_ns_last:
                fut = asyncio.get_running_loop().create_future()
                self._board_waiters.append((target, fut))
                await fut
                return
        await self.after_samples(settle_samples)

    async def _hold_motion(self) -> None:
        """Hold = disable motion on the board (safe state); idempotent."""
        if self.backend.state is LifecycleState.ENABLED:
            with contextlib.suppress(BackendError):
                await self.backend.disable()

    def _fault(self, code: str, text: str) -> None:
        self.stats.faults += 1
        for ev in self.supervisor.observe_fault(self.clock(), code, text):
            self._publish_event(ev)

    # ------------------------------------------------------------------ publishing
    def _run_idle_sinks(self) -> None:
        """Give the in-loop sinks a slice of time; while samples wait, only a backlog."""
        behind = self.backend.pending_samples > 0
        for sink in self._idle_sinks:
            if not behind:
                sink.run_pending(SINK_SLICE_S, SINK_KEEP_UP_RECORDS)
            elif sink.pending > SINK_BACKLOG_RECORDS:
                # catching up: no time to spare, but the queue must not grow (and drop)
                sink.run_pending(0.0, SINK_KEEP_UP_RECORDS)

    def _publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        route = self._routes.get(topic)
        if route is None:
            route = self._routes[topic] = self._route(topic)
        for publish in route:
            publish(topic, stamp_ns, record)

    def _route(self, topic: str) -> tuple[Callable[[str, int, Any], None], ...]:
        """The sinks that take ``topic``: a sink with a ``topics`` set (the queued sinks'
        filter, which ignores the others uncounted) gets only those; calling it with every
        topic cost a call per record and sink."""
        out = []
        for sink in self.sinks:
            topics = getattr(sink, "topics", None)
            if isinstance(topics, frozenset) and topic not in topics:
                continue
            out.append(sink.publish)
        return tuple(out)

    def _publish_event(self, ev: SupervisorEvent) -> None:
        self.stats.events += 1
        stamp = ev.stamp_ns + self.wall_offset_ns  # the link's clock -> the system clock
        self._publish(Event.topic, stamp, Event(ev.level.value, ev.code, ev.text))

    def _status_line(self, now_ns: int) -> None:
        assert self.status is not None
        dt = (now_ns - self._last_status_ns) * 1e-9 if self._last_status_ns else 0.0
        rate = (self.stats.samples - self._status_count) / dt if dt > 0 else 0.0
        self._last_status_ns, self._status_count = now_ns, self.stats.samples
        e = self.last
        if e is None:
            return
        f_g = e.force_n / G0 * 1e3
        hold = f"HOLD {','.join(self.supervisor.reasons)}" if self.supervisor.holding else "ok"
        self.status(
            f"{rate:7.1f} Hz  F = [{f_g[0]:+7.2f} {f_g[1]:+7.2f} {f_g[2]:+7.2f}] g  "
            f"+-{e.force_bound_n / G0 * 1e3:.2f} g  chi {e.chi:.3f}  "
            f"{'valid' if e.valid else 'INVALID'}  faults {self.stats.faults}  {hold}"
        )


def tty_status(line: str) -> None:
    """Overwrite one terminal line (stderr)."""
    sys.stderr.write("\r" + line + "\x1b[K")
    sys.stderr.flush()
