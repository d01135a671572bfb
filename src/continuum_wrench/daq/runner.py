"""Orchestration of ``continuum-wrench run``: the rig + sinks + signals + stats.

The rig (``daq.rig.Rig``, the one composition root) loads and checks the robot,
calibration, scenario and URL, opens and closes the link, and builds the recorder and the
service; this module adds what a run is: the view, the sinks' threads, signals, the move,
``--duration`` and the summary.

``await run_service(RunOptions(...))`` opens the backend, optionally enables motion and
moves to ``psi_deg``, runs the :class:`~continuum_wrench.daq.service.AcquisitionService`
until ``duration_s`` or SIGINT/SIGTERM, then shuts down in order: motion disabled (the
loop's own ``finally``), sinks drained and closed (the recording finished), backend closed
(with a timeout). It returns the run summary (``RunStats.summary()`` plus sink stats).

Scenario times (``[[load]] start_s``/``end_s``) count from the simulated board's first
sample (the plant's time starts there, whatever the board's start-up took);
``scenario_t0_ns`` in the summary is that sample's stamp on the host.

Clocks: ``run`` keeps real time on the simulator unless the URL says ``clock=virtual``
(it is the live display); the summary and the recording's run parameters say which
(``clock``). On real time the summary says when the loop ran below 95 % of the board's
nominal rate (``rate_low``) and the command warns.

A calibration file is checked against the robot and the board once the link is open
(``Calibration.check_applies``): fitted for another robot or board it is refused
(``force_calibration`` applies it anyway, with a warning). Without a file, the load
cells' range is the one the board reports (DEVICE_INFO).
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import json
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.actuation.units import Calibration
from continuum_wrench.daq.rig import (
    PACKAGED_SCENARIOS,
    SWITCH_INTERVAL_S,
    HostPolicy,
    Rig,
    RigOptions,
    board_params,
    calibration_for,
    check_goal,
    load_scenario_text,
)
from continuum_wrench.daq.service import AcquisitionService, tty_status
from continuum_wrench.daq.supervisor import Supervisor
from continuum_wrench.errors import ContinuumWrenchError, InputError, RecordingStoppedError
from continuum_wrench.host.cpu import leave_loop_cpu
from continuum_wrench.logging import (
    CanRx,
    CanTx,
    CycleTiming,
    Event,
    IdleTimeSink,
    QueuedSink,
    Sink,
)

__all__ = [
    "PACKAGED_SCENARIOS",
    "SAMPLE_CLOCK_METADATA",
    "RunOptions",
    "board_params",
    "calibration_for",
    "calibration_toml",
    "check_goal",
    "load_scenario_text",
    "rig_options",
    "run_failure",
    "run_service",
    "write_stats",
]

SINK_CLOSE_TIMEOUT_S = 5.0
DURATION_GRACE_S = 5.0
#: below this fraction of the board's nominal sample rate a real-time run warns
RATE_LOW_FRACTION = 0.95


@dataclass
class RunOptions:
    """Everything ``continuum-wrench run`` can be asked for (SI; paths for files)."""

    backend_url: str = "sim://"
    config_path: Path | None = None
    calibration_path: Path | None = None
    record_path: Path | None = None
    view: bool = False
    save_view_path: Path | None = None
    duration_s: float | None = None
    scenario: str | Path | Mapping[str, Any] | None = None  # path, packaged name or mapping
    stats_json_path: Path | None = None
    psi_deg: Sequence[float] | None = None
    move_duration_s: float | None = None
    enable_motion: bool = False  # required for a move on a non-simulated backend
    status: bool | None = None  # live status line; None: only when stderr is a TTY
    extra_sinks: Sequence[Sink] = ()  # more sinks (each behind its own QueuedSink)
    queue_size: int = 20_000
    backend_options: Mapping[str, Any] = field(default_factory=dict)
    signals: bool = True  # install SIGINT/SIGTERM handlers (main thread only)
    supervisor: Supervisor | None = None  # default: Supervisor() (50 ms stale rule)
    switch_interval_s: float = SWITCH_INTERVAL_S  # sys.setswitchinterval during the run
    #: the loop thread's CPU (``host.cpu.place_loop``): "auto" (a CPU of its own when there are
    #: two or more; the board and view children go to the others), a CPU number, or None
    loop_cpu: str | int | None = "auto"
    #: called with the service once the backend is open (and enabled for --psi-deg), just
    #: before the loop starts; awaited if it returns an awaitable (teleop attaches its
    #: controller and link here, ``move`` starts its move)
    on_start: Callable[[AcquisitionService], Any] | None = None
    #: a goal (degrees) that ``on_start`` will move to: checked like ``psi_deg`` (length,
    #: bend limits, actuator windows) before anything opens, but not moved to by the runner
    goal_psi_deg: Sequence[float] | None = None
    #: apply a calibration fitted for another robot or board (``--force``), with a warning
    force_calibration: bool = False
    #: the simulator's clock when the URL names none (None: the environment's, else real)
    sim_clock: str | None = None
    #: record every CAN frame, both directions, on /can/rx and /can/tx (``--record-can``;
    #: needs ``record_path`` and a link with a frame tap: can://, sim://)
    record_can: bool = False
    #: serve the topics live to Foxglove (``--foxglove``): (host, port), None = no
    foxglove: tuple[str, int] | None = None
    #: tare in the commanded pose (``--tare``): after the move to ``psi_deg`` (or at the
    #: start), motion is disabled and the load cells read the pose's own forces (eq. 13)
    tare: bool = False
    #: the per-sample estimator: "paper" (eqs. 16/17) or "twist" (daq.pipeline.make_estimator)
    estimator: str = "paper"


#: the MCAP metadata record with the sample clock's quality, written at the end of a run
SAMPLE_CLOCK_METADATA = "sample_clock"
#: samples a ``--tare`` averages (0.2 s at 1 kHz), after TARE_SETTLE_SAMPLES to settle (the
#: simulated robot creeps for a few hundred ms after a move: 0.04-0.6 g left after 0.5 s)
TARE_SAMPLES = 200
TARE_SETTLE_SAMPLES = 500


async def _tare_in_pose(service: AcquisitionService, move: asyncio.Task[Any] | None) -> None:
    """``--tare``: once the move (if any) has arrived, disable motion (the lead screws hold
    the pose) and tare the load cells to the pose's own forces."""
    if move is not None:
        await move  # a failed move: no tare (the move's error is the run's)
    # the robot settles in the pose, counted from the board's disable (a virtual clock's
    # run repeats sample for sample)
    await service.disable_motion(settle_samples=TARE_SETTLE_SAMPLES)
    await service.tare(TARE_SAMPLES, in_pose=True)


def _tap_can(backend: Any, sink: Sink, url: str, service: AcquisitionService) -> None:
    """Every CAN frame the link sends or receives goes to ``sink`` as /can/rx or /can/tx
    (``--record-can``), stamped with the bus's time of the frame on the system clock; on a
    simulated board's own clock (virtual, paced) with the service's time of it instead,
    the samples' time base."""
    tap = getattr(backend, "tap_frames", None)
    if tap is None:
        raise InputError(f"--record-can needs a CAN link (can://, sim://); {url} has no frames")
    kinds = {"rx": CanRx, "tx": CanTx}
    bus_time = getattr(backend, "clock", "real") == "real"

    def on_frame(f: Any) -> None:
        cls = kinds[f.direction]
        data = b"" if f.is_remote else bytes(f.data)
        frame = cls(f.arbitration_id, f.is_remote, f.is_extended, f.is_error, f.dlc, data, f.bus)
        sink.publish(cls.topic, f.timestamp_ns if bus_time else service.time_ns(), frame)

    tap(on_frame)


def rig_options(o: RunOptions) -> RigOptions:
    """The rig a run is made of (``daq.rig``: the one composition root)."""
    return RigOptions.of(o)


def calibration_toml(cal: Calibration) -> str:
    """TOML text that ``Calibration.from_mapping`` reads back to the same numbers (bits):
    ``Calibration.to_toml``, the format's one owner (kept here for existing callers)."""
    return cal.to_toml()


def write_stats(path: Path, summary: Mapping[str, Any]) -> None:
    """Write the summary as JSON (NaN for an empty latency set)."""
    try:
        Path(path).write_text(json.dumps(summary, indent=2, default=_jsonable) + "\n")
    except OSError as exc:
        raise InputError(f"cannot write stats to {path}: {exc}") from exc


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


async def run_service(options: RunOptions) -> dict[str, Any]:
    """Run the acquisition service as ``continuum-wrench run`` does; returns the summary."""
    o = options
    # everything is loaded and checked before anything opens (the rig), goals included
    rig = Rig(rig_options(o))
    if o.record_can and o.record_path is None:
        raise InputError("--record-can records into the --record file: give --record OUT.mcap")
    psi_rad = rig.check_goal(o.psi_deg) if o.psi_deg is not None else None
    if o.goal_psi_deg is not None:
        check_goal(rig.model, o.goal_psi_deg, rig.limits)
    with rig.host_policy() as policy:
        return await _run(o, rig, policy, psi_rad)


async def _run(
    o: RunOptions, rig: Rig, policy: HostPolicy, psi_rad: np.ndarray | None
) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    service: AcquisitionService | None = None

    def on_sink_error(name: str, exc: BaseException) -> None:
        loop.call_soon_threadsafe(_sink_failed, name, exc)

    def _sink_failed(name: str, exc: BaseException) -> None:
        if service is None:
            return
        if isinstance(exc, RecordingStoppedError):
            # the service's own fault path: event + latched hold + motion disabled
            service.fault("RECORDING_FAILED", f"{name}: {exc}")
            holds.append(loop.create_task(service.disable_motion()))
        else:
            service.stats.sink_errors += 1
            service.report("SINK_ERROR", f"{name}: {exc!r}")

    holds: list[asyncio.Task[None]] = []
    rec: Any = None
    sinks: list[QueuedSink | IdleTimeSink] = []
    opened = False
    try:
        if o.view or o.save_view_path is not None:
            from continuum_wrench.logging.rerun_sink import VIEW_TOPICS, rerun_view_in_child

            # in a child process: the Rerun SDK holds the interpreter lock for ms per batch
            view = (
                rerun_view_in_child("save", o.save_view_path, on_thread_start=leave_loop_cpu)
                if o.save_view_path is not None
                else rerun_view_in_child("serve", on_thread_start=leave_loop_cpu)
            )
            if o.view:
                print(f"Rerun view: open a viewer on {view.url}", file=sys.stderr)
            # thinned before it is queued, pickled in the loop's own time; a sender thread
            # writes the pipe
            sinks.append(
                IdleTimeSink(
                    view,
                    o.queue_size,
                    name="rerun",
                    on_error=on_sink_error,
                    topics=VIEW_TOPICS,
                    admit=view.thinning(),
                )
            )
        if o.foxglove is not None:
            from continuum_wrench.logging.foxglove_sink import foxglove_view_in_child

            live = foxglove_view_in_child(*o.foxglove, on_thread_start=leave_loop_cpu)
            print(f"Foxglove view: open a connection to {live.info['url']}", file=sys.stderr)
            sinks.append(
                IdleTimeSink(
                    live,
                    o.queue_size,
                    name="foxglove",
                    on_error=on_sink_error,
                    topics=live.topics,
                    admit=live.thinning(),
                )
            )
        for i, extra in enumerate(o.extra_sinks):
            sinks.append(
                QueuedSink(
                    extra,
                    o.queue_size,
                    name=f"extra{i}",
                    on_error=on_sink_error,
                    on_thread_start=leave_loop_cpu,
                )
            )
        # what the set-up built (sinks, codecs, modules imported on the way) lives for the
        # whole run; before the board starts sending
        policy.freeze()
        opened = True
        backend = await rig.open()  # the calibration is checked against this board
        if o.record_path is not None:
            params = {
                "duration_s": o.duration_s,
                "psi_deg": list(o.psi_deg) if o.psi_deg is not None else None,
                "move_duration_s": o.move_duration_s,
            }
            rec = rig.recorder(o.record_path, params)
            # in the loop's own time after each cycle (its file writes in a thread of its
            # own): a worker thread would fight the loop for the interpreter lock
            mcap = IdleTimeSink(rec, o.queue_size, name="mcap", on_error=on_sink_error)
            sinks.insert(0, mcap)

        show_status = sys.stderr.isatty() if o.status is None else o.status
        stamps = _LastStamp(o.duration_s)
        service = rig.service(
            [*sinks, stamps],
            supervisor=o.supervisor,
            status=tty_status if show_status else None,
        )
        if o.record_can:
            _tap_can(backend, mcap, rig.url, service)  # record_can needs record_path
    except BaseException:
        for s in sinks:
            s.close(SINK_CLOSE_TIMEOUT_S)
        if opened:
            await rig.close()
        raise

    stamps.stop_with(service.stop)
    installed: list[int] = []
    move_error: str | None = None
    tare_error: str | None = None
    backend_close = "not closed"
    try:
        pinned = policy.place_loop()
        service.stats.loop_cpu = pinned
        if o.signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(sig, service.stop)
                    installed.append(sig)
        if psi_rad is not None:
            await backend.enable()
        if o.on_start is not None:
            started = o.on_start(service)
            if inspect.isawaitable(started):
                await started
        policy.freeze(collect=False)  # and what opening the link built (the board sends)
        run_task = asyncio.create_task(service.run(None))
        watch = asyncio.create_task(_stop_after(service, stamps, o.duration_s))
        move_task = None
        if psi_rad is not None:
            move_task = asyncio.create_task(service.move_to(psi_rad, o.move_duration_s))
        tare_task = asyncio.create_task(_tare_in_pose(service, move_task)) if o.tare else None
        try:
            await run_task
        finally:
            watch.cancel()
            if move_task is not None:
                if not move_task.done():
                    move_task.cancel()
                results = await asyncio.gather(move_task, return_exceptions=True)
                if isinstance(results[0], BaseException):
                    move_error = str(results[0]) or type(results[0]).__name__
            if tare_task is not None:
                if not tare_task.done():
                    tare_task.cancel()
                (tared,) = await asyncio.gather(tare_task, return_exceptions=True)
                if isinstance(tared, asyncio.CancelledError):
                    tare_error = "the run ended before the tare did"
                elif isinstance(tared, BaseException):
                    tare_error = str(tared) or type(tared).__name__
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        if show_status:
            sys.stderr.write("\n")
        if o.record_can:
            backend.tap_frames(None)  # type: ignore[attr-defined]  # no frame after the close
        if rec is not None and service.stats.sample_clock:
            # how the stamps were tied to the system clock, known only now (docs/logging.md)
            with contextlib.suppress(ContinuumWrenchError):  # a failed recorder said why
                rec.add_metadata(SAMPLE_CLOCK_METADATA, service.stats.sample_clock)
        # the loop's finally has disabled motion; now finish the recording, then the link
        await asyncio.to_thread(_close_sinks, sinks)
        backend_close = await rig.close()

    st = service.stats
    sink_stats = [s.stats() for s in sinks]
    st.sink_drops = sum(s["dropped"] for s in sink_stats)
    st.sink_errors = max(st.sink_errors, sum(s["errors"] for s in sink_stats))
    summary = st.summary()
    summary["sinks"] = sink_stats
    summary["move_error"] = move_error
    summary["tare_error"] = tare_error
    summary["backend_close"] = backend_close
    summary["backend"] = rig.url
    summary["record"] = str(o.record_path) if o.record_path else None
    summary["scenario_t0_ns"] = stamps.first_ns if rig.scenario is not None else None
    summary["clock"] = backend.clock
    assert backend.config.rates is not None
    nominal = backend.config.rates.sample_rate_hz
    summary["nominal_rate_hz"] = nominal
    # the rate the samples came at (their stamps), not samples / run time: the start-up and
    # a hold at the end are not the board's rate
    span_s = (stamps.stamp_ns - (stamps.first_ns or stamps.stamp_ns)) * 1e-9
    rate = (st.samples - 1) / span_s if span_s >= 1.0 else None
    summary["sample_rate_hz"] = rate
    summary["rate_low"] = (
        backend.clock != "virtual" and rate is not None and rate < RATE_LOW_FRACTION * nominal
    )
    if summary["rate_low"]:
        print(
            f"continuum-wrench: warning: samples came at {rate:.0f} Hz, below "
            f"{RATE_LOW_FRACTION:.0%} of the board's {nominal:.0f} Hz ({summary['gaps']} gaps, "
            f"{summary['lost_samples']} samples lost): the machine is too busy for real time",
            file=sys.stderr,
        )
    summary["failure"] = run_failure(summary, stamps.failure_texts)
    if o.stats_json_path is not None:
        write_stats(o.stats_json_path, summary)
    return summary


#: events that mean the run failed, not only held motion: the link or the board is lost or
#: faulted, the recording is incomplete, the load cells cannot be trusted (the command
#: line exits 3 on them, ``EXIT_FAILED``)
FAILURE_CODES = frozenset(
    (
        "DISCONNECTED",
        "DEVICE_FAULT",
        "BACKEND_ERROR",
        "CONTROLLER_ERROR",
        "RECORDING_FAILED",
        "LOAD_CELL_STUCK",
    )
)


def run_failure(summary: Mapping[str, Any], texts: Mapping[str, str] | None = None) -> str | None:
    """One line saying why a finished run failed, or None if it did not (issue 14: a run
    whose move aborted or that ended in a fault must not look like a success). ``texts``:
    the last event text of each code, for the line."""
    error = summary.get("move_error")
    held = [str(c) for c in summary.get("hold_reasons") or ()]
    failed = [c for c in held if c in FAILURE_CODES]
    text = (texts or {}).get(failed[0]) if failed else None
    why = f" ({failed[0]}: {' '.join(text.split())})" if text else ""
    if error and error != "CancelledError":  # cancelled: the run ended before the move did
        cause = why or (f" (held: {', '.join(held)})" if held else "")
        return f"the move to --psi-deg failed: {' '.join(str(error).split())}{cause}"
    tare = summary.get("tare_error")
    if tare and not error:
        return f"--tare failed: {' '.join(str(tare).split())}"
    if failed:
        return f"the run ended in a fault: {', '.join(failed)}{why}"
    return None


_TIMING, _EVENTS = CycleTiming.topic, Event.topic


class _LastStamp:
    """In-loop sink that remembers the newest sample stamp published (one assignment) and
    the last text of each event that makes a run a failure (:data:`FAILURE_CODES`)."""

    #: the topics it reads (the service routes it no others: ``AcquisitionService._route``)
    topics = frozenset((_TIMING, _EVENTS))

    def __init__(self, duration_s: float | None = None) -> None:
        self.stamp_ns = 0
        self.first_ns: int | None = None
        self.failure_texts: dict[str, str] = {}
        self._span_ns = None if duration_s is None else int(duration_s * 1e9)
        #: called once, in the cycle of the sample that completes ``duration_s``
        self._stop: Callable[[], None] | None = None

    def stop_with(self, stop: Callable[[], None]) -> None:
        self._stop = stop

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        if topic == _TIMING:
            self.stamp_ns = stamp_ns
            if self.first_ns is None:
                self.first_ns = stamp_ns
            span = self._span_ns
            if span is not None and stamp_ns - self.first_ns >= span and self._stop is not None:
                # the cycle of the sample that completes --duration is the last: the same
                # sample on every run of a virtual-clock rig, whatever the machine's load
                self._stop()
                self._stop = None
        elif topic == _EVENTS and record.get("code") in FAILURE_CODES:
            self.failure_texts[str(record["code"])] = str(record.get("text", ""))

    def close(self) -> None:
        return None


async def _stop_after(
    service: AcquisitionService, stamps: _LastStamp, duration_s: float | None
) -> None:
    """The bound of ``--duration`` when samples stop arriving: duration + DURATION_GRACE_S
    on the link's clock. The run itself stops on the sample that completes the span
    (``_LastStamp``), counted in sample time, so that a loop running behind still
    processes and records every sample of the requested span."""
    if duration_s is None:
        return
    hard = service.clock() + int((duration_s + DURATION_GRACE_S) * 1e9)
    while (left_ns := hard - service.clock()) > 0:
        # at most a second at a time (the link's clock may be a simulated board's), not
        # every 50 ms: each wake-up of the loop costs it a cold start
        await asyncio.sleep(min(max(left_ns * 1e-9, 0.05), 1.0))
    service.stop()


def _close_sinks(sinks: Sequence[QueuedSink | IdleTimeSink]) -> None:
    for s in sinks:
        s.close(SINK_CLOSE_TIMEOUT_S)
