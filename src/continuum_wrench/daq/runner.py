"""Orchestration of ``continuum-wrench run``: backend + estimator + sinks + signals + stats.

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
import gc
import inspect
import json
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np

from continuum_wrench._cpu import check_cpu, place_loop
from continuum_wrench.actuation.backend import Backend, BackendConfig
from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.limits import CommandLimits
from continuum_wrench.actuation.link_budget import LinkRates
from continuum_wrench.actuation.registry import open_backend, parse_query
from continuum_wrench.actuation.units import Calibration
from continuum_wrench.daq.service import AcquisitionService, tty_status
from continuum_wrench.daq.supervisor import Supervisor
from continuum_wrench.errors import (
    ConfigError,
    InputError,
    OutOfRangeError,
    RecordingStoppedError,
    SafetyError,
)
from continuum_wrench.logging import IdleTimeSink, McapRecorder, QueuedSink, RecordingInfo, Sink

__all__ = [
    "RunOptions",
    "calibration_toml",
    "check_goal",
    "load_scenario_text",
    "run_failure",
    "run_service",
    "write_stats",
]

#: Names ``--scenario`` accepts for the scenarios shipped in ``continuum_wrench/data``.
PACKAGED_SCENARIOS = {"demo": "demo_scenario.toml"}

#: The interpreter's thread switch interval during a run. Measured on the 2-core VM with the
#: in-process simulator (benchmarks/bench_service.py --switch-interval): 5 ms gave a loop
#: latency p50 of 0.6 ms against 2.6 ms at 2e-4 s, so the interpreter default is kept.
SWITCH_INTERVAL_S = 5e-3
BACKEND_CLOSE_TIMEOUT_S = 5.0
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
    #: the loop thread's CPU (``_cpu.place_loop``): "auto" (a CPU of its own when there are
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


def _is_sim(url: str) -> bool:
    return urlsplit(url).scheme in ("sim", "sim+serial")


def load_scenario_text(scenario: str | Path) -> tuple[str, str]:
    """``(name, TOML text)`` of a scenario given by packaged name (``demo``) or path."""
    name = str(scenario)
    if name in PACKAGED_SCENARIOS:
        res = resources.files("continuum_wrench.data").joinpath(PACKAGED_SCENARIOS[name])
        return name, res.read_text(encoding="utf-8")
    try:
        return name, Path(scenario).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        known = ", ".join(sorted(PACKAGED_SCENARIOS))
        raise ConfigError(f"cannot read scenario {scenario} ({exc}); packaged: {known}") from exc


def _parse_toml(text: str, what: str) -> dict[str, Any]:
    from continuum_wrench import schema

    return schema.loads_toml(text, what)


def check_goal(model: Any, psi_deg: Sequence[float], limits: CommandLimits) -> np.ndarray:
    """A goal configuration (``--psi-deg``, degrees) as radians, refused before anything
    opens when it has the wrong length, lies outside a segment's bend limit or puts an
    actuator outside its position window (an error naming ``--psi-deg`` and the limit)."""
    n = model.n_segments
    if len(psi_deg) != 2 * n:
        raise InputError(
            f"--psi-deg needs {2 * n} values (theta_tL, delta_t per segment) for "
            f"this {n}-segment robot, got {len(psi_deg)}"
        )
    psi = np.radians(np.asarray(psi_deg, dtype=float))
    try:
        model.check_psi(psi)
    except OutOfRangeError as exc:
        raise OutOfRangeError(f"--psi-deg {_deg_list(psi_deg)}: {exc}") from exc
    q = np.asarray(model.joint_values(psi), dtype=float)
    lo, hi = np.asarray(limits.position_min_m), np.asarray(limits.position_max_m)
    bad = (q < lo) | (q > hi)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise OutOfRangeError(
            f"--psi-deg {_deg_list(psi_deg)}: actuator {k} would be at {q[k]:.6g} m, outside "
            f"its position window [{lo[k]:.6g}, {hi[k]:.6g}] m"
        )
    return psi


def _deg_list(values: Sequence[float]) -> str:
    return ",".join(f"{v:g}" for v in values)


def _validate_scenario(
    scenario: Mapping[str, Any], url: str, o: RunOptions, n_segments: int, name: str | None
) -> dict[str, Any]:
    """The whole scenario checked before anything opens or starts (a typed error naming the
    file, table and key): ``sim_backend.scenario``, imported only for a simulated rig."""
    from continuum_wrench.sim_backend.scenario import validate_scenario

    config = o.backend_options.get("config")
    plant = parse_query(urlsplit(url).query).get("plant")
    return validate_scenario(
        scenario,
        config.n_segments if config is not None else n_segments,
        name=None if name == "<mapping>" else name,
        plant=o.backend_options.get("plant_factory") is None,
        plant_model=plant if plant in ("arc", "cosserat") else None,
    )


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


class _Setup:
    """What the runner builds before the loop: model, calibration, scenario, texts."""

    def __init__(self, o: RunOptions) -> None:
        from continuum_wrench.estimation import RobotModel

        check_cpu(o.loop_cpu)  # a CPU that cannot be had fails before anything is opened
        if o.config_path is not None:
            self.model = RobotModel.from_toml(o.config_path)
            self.robot_text = Path(o.config_path).read_text(encoding="utf-8")
        else:
            self.model = RobotModel.reference()
            self.robot_text = (
                resources.files("continuum_wrench.data")
                .joinpath("reference_robot.toml")
                .read_text(encoding="utf-8")
            )
        n = self.model.n_segments
        if o.calibration_path is not None:
            self.calibration = Calibration.from_toml(o.calibration_path, n)
            self.calibration_text = Path(o.calibration_path).read_text(encoding="utf-8")
        else:
            self.calibration = Calibration.default(n)
            self.calibration_text = self.calibration.to_toml()
        # a [kinematics] table of the calibration corrects the estimator's model (eqs. 25-26)
        self.model = self.calibration.apply_kinematics(self.model)
        url = o.backend_url
        self.scenario: dict[str, Any] | None = None
        self.scenario_name: str | None = None
        self.scenario_text: str | None = None
        parts = urlsplit(url)
        query = parse_query(parts.query)
        if "scenario" in query and o.scenario is None and _is_sim(url):
            # take it out of the URL so that its load times can be shifted (module doc)
            o_scenario: str | Path | Mapping[str, Any] | None = query.pop("scenario")
            url = urlunsplit(parts._replace(query="&".join(f"{k}={v}" for k, v in query.items())))
        else:
            o_scenario = o.scenario
        if o_scenario is not None:
            if not _is_sim(url):
                raise InputError(f"--scenario needs a simulated backend (sim://), not {url}")
            if isinstance(o_scenario, Mapping):
                self.scenario = dict(o_scenario)
                self.scenario_name = "<mapping>"
            else:
                self.scenario_name, self.scenario_text = load_scenario_text(o_scenario)
                self.scenario = _parse_toml(self.scenario_text, f"scenario {o_scenario}")
            self.scenario = _validate_scenario(
                self.scenario, url, o, self.model.n_segments, self.scenario_name
            )
        self.url = url
        self.calibration_from_file = o.calibration_path is not None
        self.psi_rad: np.ndarray | None = None
        if o.psi_deg is not None:
            self.psi_rad = check_goal(self.model, o.psi_deg, self._limits(o))
            if not (_is_sim(url) or o.enable_motion):
                raise SafetyError(
                    f"moving a real rig ({url}) needs --enable-motion as well as --psi-deg"
                )
        if o.goal_psi_deg is not None:
            check_goal(self.model, o.goal_psi_deg, self._limits(o))

    def _limits(self, o: RunOptions) -> CommandLimits:
        config = o.backend_options.get("config")
        if config is not None and config.limits is not None:
            return config.limits
        return BackendConfig(n_segments=self.model.n_segments).limits  # type: ignore[return-value]

    def run_params(self, o: RunOptions) -> dict[str, Any]:
        return {
            "backend": o.backend_url,
            "config": str(o.config_path) if o.config_path else "reference",
            "calibration": str(o.calibration_path) if o.calibration_path else "default",
            "scenario": self.scenario_name,
            "duration_s": o.duration_s,
            "psi_deg": list(o.psi_deg) if o.psi_deg is not None else None,
            "move_duration_s": o.move_duration_s,
        }

    def open_backend(self, o: RunOptions) -> Backend:
        options = dict(o.backend_options)
        if options.get("config") is None:
            # with a file, its load cells; without, the range the board reports
            cal = self.calibration if self.calibration_from_file else None
            n = self.model.n_segments
            period = ((self.scenario or {}).get("device") or {}).get("sample_period_s")
            # a simulated board set to another rate: the host expects that rate
            rates = LinkRates(n_segments=n, sample_rate_hz=1.0 / period) if period else None
            options["config"] = BackendConfig(n_segments=n, calibration=cal, rates=rates)
        if self.scenario is not None:
            options["scenario"] = self.scenario
        return open_backend(self.url, **options)

    def after_open(self, o: RunOptions, backend: Backend) -> list[str]:
        """Check the calibration against this robot and board (``calibration_for``)."""
        self.calibration, warnings = calibration_for(
            self.calibration,
            o.calibration_path,
            self.model.digest(),
            backend,
            force=o.force_calibration,
        )
        if o.calibration_path is None:
            self.calibration_text = self.calibration.to_toml()
        return warnings


def calibration_for(
    calibration: Calibration,
    path: Path | None,
    robot_digest: str,
    backend: Backend,
    *,
    force: bool = False,
) -> tuple[Calibration, list[str]]:
    """The calibration a run uses once its link is open, and the warnings to print.

    A file (``path``) is checked against this robot and the board (``check_applies``: a
    mismatch raises unless ``force``); without one, the load cells are read with the range
    the board reported (the backend's), and a board that reported none is a warning."""
    if path is not None:
        return calibration, calibration.check_applies(
            robot_digest, backend.device_info, force=force, source=str(path)
        )
    warnings = []
    if backend.device_info is None:
        warnings.append(
            f"{backend.url} reported no load-cell range (DEVICE_INFO): the nominal "
            f"{1.0 / calibration.load_cells.gain_n_per_count[0]:g} counts/N is assumed"
        )
    return replace(calibration, load_cells=backend.calibration.load_cells), warnings


def board_params(backend: Backend) -> dict[str, Any]:
    """The board's identity as a recording's run parameters record it: ``device_info``
    (``board_id``, ``counts_per_n``, ``offset_counts``), absent when the board reported
    none. ``calibrate`` and ``replay`` check a calibration against it."""
    info = backend.device_info
    if info is None:
        return {}
    return {
        "device_info": {
            "board_id": info.board_id,
            "counts_per_n": info.counts_per_n,
            "offset_counts": info.offset_counts,
        }
    }


def _truth_of(backend: Backend) -> Any:
    """A callable with the simulated plant's truth, or None for real hardware."""
    sim = getattr(backend, "simulator", None)
    return None if sim is None else sim.truth


async def _close_backend(backend: Backend) -> str:
    try:
        await asyncio.wait_for(backend.close(), BACKEND_CLOSE_TIMEOUT_S)
    except TimeoutError:
        return f"timeout after {BACKEND_CLOSE_TIMEOUT_S} s"
    return "ok"


async def run_service(options: RunOptions) -> dict[str, Any]:
    """Run the acquisition service as ``continuum-wrench run`` does; returns the summary."""
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(options.switch_interval_s)
    # the objects built so far (model, codecs, rerun, numpy) live for the whole run: freeze
    # them out of the cyclic collector so that its full passes stay short during the loop
    gc.collect()
    gc.freeze()
    try:
        return await _run(options)
    finally:
        gc.unfreeze()
        sys.setswitchinterval(old_switch)


async def _run(o: RunOptions) -> dict[str, Any]:
    setup = _Setup(o)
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
    sinks: list[QueuedSink | IdleTimeSink] = []
    backend: Backend | None = None
    try:
        if o.view or o.save_view_path is not None:
            from continuum_wrench.logging.rerun_sink import VIEW_TOPICS, rerun_view_in_child

            # in a child process: the Rerun SDK holds the interpreter lock for ms per batch
            view = (
                rerun_view_in_child("save", o.save_view_path)
                if o.save_view_path is not None
                else rerun_view_in_child("serve")
            )
            if o.view:
                print(f"Rerun view: open a viewer on {view.url}", file=sys.stderr)
            # thinned and pickled in the loop's own time; a sender thread writes the pipe
            sinks.append(
                IdleTimeSink(
                    view, o.queue_size, name="rerun", on_error=on_sink_error, topics=VIEW_TOPICS
                )
            )
        for i, extra in enumerate(o.extra_sinks):
            sinks.append(QueuedSink(extra, o.queue_size, name=f"extra{i}", on_error=on_sink_error))
        # what the set-up built (sinks, codecs, modules imported on the way) lives for the
        # whole run: out of the collector's full passes too (the first such pass, 10-30 ms
        # on the 2-core VM, had stalled the loop mid-run). Before the board starts sending.
        gc.collect()
        gc.freeze()
        backend = setup.open_backend(o)
        await backend.open()
        # the calibration is checked against this board, and the recording says what the
        # conversions use (the board's range when there is no file) and on which clock
        for line in setup.after_open(o, backend):
            print(f"continuum-wrench: warning: {line}", file=sys.stderr)
        if o.record_path is not None:
            attachments = {"scenario.toml": setup.scenario_text} if setup.scenario_text else None
            params = {**setup.run_params(o), "clock": backend.clock, **board_params(backend)}
            info = RecordingInfo(
                robot_config_toml=setup.robot_text,
                calibration_toml=setup.calibration_text,
                run_params=params,
            )
            rec = McapRecorder(o.record_path, metadata=info, attachments=attachments)
            # in the loop's own time after each cycle (its file writes in a thread of its
            # own): a worker thread would fight the loop for the interpreter lock
            sinks.insert(0, IdleTimeSink(rec, o.queue_size, name="mcap", on_error=on_sink_error))
    except BaseException:
        for s in sinks:
            s.close(SINK_CLOSE_TIMEOUT_S)
        if backend is not None and backend.state is not LifecycleState.CLOSED:
            await _close_backend(backend)
        raise

    show_status = sys.stderr.isatty() if o.status is None else o.status
    stamps = _LastStamp(o.duration_s)
    service = AcquisitionService(
        backend,
        setup.model,
        [*sinks, stamps],
        supervisor=o.supervisor,
        truth=_truth_of(backend),
        status=tty_status if show_status else None,
    )
    stamps.stop_with(service.stop)
    installed: list[int] = []
    move_error: str | None = None
    backend_close = "not closed"
    placement = contextlib.ExitStack()
    try:
        pinned = placement.enter_context(place_loop(o.loop_cpu))
        service.stats.loop_cpu = None if pinned is None else pinned.loop_cpu
        if o.signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.add_signal_handler(sig, service.stop)
                    installed.append(sig)
        if setup.psi_rad is not None:
            await backend.enable()
        if o.on_start is not None:
            started = o.on_start(service)
            if inspect.isawaitable(started):
                await started
        gc.freeze()  # and what opening the link built (no collection: the board is sending)
        run_task = asyncio.create_task(service.run(None))
        watch = asyncio.create_task(_stop_after(service, stamps, o.duration_s))
        move_task = None
        if setup.psi_rad is not None:
            move_task = asyncio.create_task(service.move_to(setup.psi_rad, o.move_duration_s))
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
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        if show_status:
            sys.stderr.write("\n")
        # the loop's finally has disabled motion; now finish the recording, then the link
        try:
            await asyncio.to_thread(_close_sinks, sinks)
            backend_close = await _close_backend(backend)
        finally:
            placement.close()  # every thread and helper back where it was

    st = service.stats
    sink_stats = [s.stats() for s in sinks]
    st.sink_drops = sum(s["dropped"] for s in sink_stats)
    st.sink_errors = max(st.sink_errors, sum(s["errors"] for s in sink_stats))
    summary = st.summary()
    summary["sinks"] = sink_stats
    summary["move_error"] = move_error
    summary["backend_close"] = backend_close
    summary["backend"] = setup.url
    summary["record"] = str(o.record_path) if o.record_path else None
    summary["scenario_t0_ns"] = stamps.first_ns if setup.scenario is not None else None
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
    if failed:
        return f"the run ended in a fault: {', '.join(failed)}{why}"
    return None


class _LastStamp:
    """In-loop sink that remembers the newest sample stamp published (one assignment) and
    the last text of each event that makes a run a failure (:data:`FAILURE_CODES`)."""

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
        if topic == "/timing":
            self.stamp_ns = stamp_ns
            if self.first_ns is None:
                self.first_ns = stamp_ns
            span = self._span_ns
            if span is not None and stamp_ns - self.first_ns >= span and self._stop is not None:
                # the cycle of the sample that completes --duration is the last: the same
                # sample on every run of a virtual-clock rig, whatever the machine's load
                self._stop()
                self._stop = None
        elif topic == "/events" and record.get("code") in FAILURE_CODES:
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
    while service.clock() < hard:
        await asyncio.sleep(0.05)
    service.stop()


def _close_sinks(sinks: Sequence[QueuedSink | IdleTimeSink]) -> None:
    for s in sinks:
        s.close(SINK_CLOSE_TIMEOUT_S)
