"""The rig: the one composition root of ``run``, ``move``, ``teleop``, ``bench`` and ``palpate``.

:class:`Rig` alone loads and validates, before anything opens:

- the robot (``config_path`` or the reference robot) and its text for the recording;
- the calibration (a file or the default) with the kinematic corrections it carries
  (eqs. 25-26: ``Calibration.apply_kinematics``);
- the scenario (a packaged name, a path or a mapping; a simulated rig only);
- the backend URL and its options: the backend object is built here (not opened), so that
  a bad URL, query key or scenario table fails before any process or port is touched.

Then, in order: :meth:`Rig.open` opens the link and checks the calibration against this
robot and the board it reported (``Calibration.check_applies``; a mismatch is refused
unless ``force_calibration``); :meth:`Rig.recorder` builds the MCAP recorder with the
robot, the calibration in use, the scenario and the run parameters (``clock``,
``device_info``) that ``calibrate`` and ``replay`` check; :meth:`Rig.service` builds the
acquisition service; :meth:`Rig.close` closes the link (with a timeout). The host's policy
for a run (thread switch interval, the cyclic GC frozen after set-up, the loop's CPU) is
:meth:`Rig.host_policy`.

What only a simulated rig can do (its truth, run-time loads) is reached through the
optional :class:`~continuum_wrench.actuation.backend.Simulated` protocol, never by the
backend's name; whether a URL is simulated before it is built is what its scheme was
registered with (``registry.is_simulated``).
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np

from continuum_wrench.actuation.backend import (
    Backend,
    BackendConfig,
    SimulatorControl,
    simulator_of,
)
from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.limits import CommandLimits
from continuum_wrench.actuation.link_budget import LinkRates
from continuum_wrench.actuation.registry import is_simulated, open_backend, parse_query
from continuum_wrench.actuation.units import Calibration
from continuum_wrench.daq.service import AcquisitionService
from continuum_wrench.daq.supervisor import Supervisor
from continuum_wrench.errors import ConfigError, InputError, OutOfRangeError, SafetyError
from continuum_wrench.host.cpu import check_cpu, leave_loop_cpu
from continuum_wrench.host.policy import HostPolicy
from continuum_wrench.logging import McapRecorder, RecordingInfo, Sink

__all__ = [
    "PACKAGED_SCENARIOS",
    "Rig",
    "RigOptions",
    "board_params",
    "calibration_for",
    "check_goal",
    "is_simulated",
    "load_calibration",
    "load_robot",
    "load_scenario_text",
]

#: Names ``--scenario`` accepts for the scenarios shipped in ``continuum_wrench/data``.
PACKAGED_SCENARIOS = {"demo": "demo_scenario.toml"}
#: The interpreter's thread switch interval during a run. Measured on the 2-core VM with the
#: in-process simulator (benchmarks/bench_service.py --switch-interval): 5 ms gave a loop
#: latency p50 of 0.6 ms against 2.6 ms at 2e-4 s, so the interpreter default is kept.
SWITCH_INTERVAL_S = 5e-3
BACKEND_CLOSE_TIMEOUT_S = 5.0


@dataclass
class RigOptions:
    """What a rig is made of (paths for files; SI)."""

    backend_url: str = "sim://"
    config_path: Path | None = None
    calibration_path: Path | None = None
    scenario: str | Path | Mapping[str, Any] | None = None  # path, packaged name or mapping
    #: apply a calibration fitted for another robot or board (``--force``), with a warning
    force_calibration: bool = False
    #: moving a real rig needs it (a simulated one does not)
    enable_motion: bool = False
    #: more keyword options of ``registry.open_backend`` (``config`` replaces the rig's)
    backend_options: Mapping[str, Any] = field(default_factory=dict)
    #: the simulator's clock when the URL names none (``real``, ``virtual``, ``paced``);
    #: None: the environment's ``CONTINUUM_WRENCH_SIM_CLOCK``, else real
    sim_clock: str | None = None
    #: a simulated rig on real time shares this small machine with its board: sample and
    #: board-heartbeat timeouts of this many seconds (None: the backend's defaults)
    sim_stall_tolerance_s: float | None = None
    #: the loop thread's CPU (``host.cpu.place_loop``): "auto", a CPU number, or None
    loop_cpu: str | int | None = "auto"
    switch_interval_s: float = SWITCH_INTERVAL_S
    #: the per-sample estimator: "paper" (eqs. 16/17) or "twist" (daq.pipeline.make_estimator)
    estimator: str = "paper"

    @classmethod
    def of(cls, options: Any, **overrides: Any) -> RigOptions:
        """The rig a command's options describe (their fields of the same names: ``run``'s
        ``RunOptions``, an experiment's ``SessionOptions``), with ``overrides``."""
        named = {f.name: getattr(options, f.name) for f in fields(cls) if hasattr(options, f.name)}
        return cls(**{**named, **overrides})


def load_robot(config_path: Path | None) -> tuple[Any, str]:
    """``(RobotModel, TOML text)``: the file's robot, or the reference robot (Table I)."""
    from continuum_wrench.estimation import RobotModel

    if config_path is not None:
        model = RobotModel.from_toml(config_path)
        return model, Path(config_path).read_text(encoding="utf-8")
    text = (
        resources.files("continuum_wrench.data")
        .joinpath("reference_robot.toml")
        .read_text(encoding="utf-8")
    )
    return RobotModel.reference(), text


def load_calibration(path: Path | None, n_segments: int) -> tuple[Calibration, str]:
    """``(Calibration, TOML text)``: the file's (validated), or the nominal default."""
    if path is not None:
        cal = Calibration.from_toml(path, n_segments)
        return cal, Path(path).read_text(encoding="utf-8")
    cal = Calibration.default(n_segments)
    return cal, cal.to_toml()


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


class Rig:
    """See the module doc: ``rig = Rig(options)``, ``await rig.open()``, ...,
    ``await rig.close()``."""

    def __init__(self, options: RigOptions) -> None:
        o = self.options = options
        check_cpu(o.loop_cpu)  # a CPU that cannot be had fails before anything is opened
        self.base_model, self.robot_text = load_robot(o.config_path)
        n = self.base_model.n_segments
        self.calibration, self.calibration_text = load_calibration(o.calibration_path, n)
        # a [kinematics] table of the calibration corrects the estimator's model (eqs. 25-26)
        self.model = self.calibration.apply_kinematics(self.base_model)
        self.simulated = is_simulated(o.backend_url)
        self.scenario: dict[str, Any] | None = None
        self.scenario_name: str | None = None
        self.scenario_text: str | None = None
        self.url = self._take_scenario(o.backend_url)
        self.warnings: list[str] = []
        self.backend = self._build_backend()

    # ---------------------------------------------------------------- before opening
    def _take_scenario(self, url: str) -> str:
        """Load the scenario (``scenario`` option, or ``scenario=`` in a sim URL, taken out
        of it so that the recording can attach its text); the URL without it."""
        o = self.options
        source: str | Path | Mapping[str, Any] | None = o.scenario
        parts = urlsplit(url)
        query = parse_query(parts.query)
        if "scenario" in query and source is None and self.simulated:
            source = query.pop("scenario")
            url = urlunsplit(parts._replace(query="&".join(f"{k}={v}" for k, v in query.items())))
        if source is None:
            return url
        if not self.simulated:
            raise InputError(f"--scenario needs a simulated backend (sim://), not {url}")
        if isinstance(source, Mapping):
            self.scenario = dict(source)
            return url
        from continuum_wrench import schema

        self.scenario_name, self.scenario_text = load_scenario_text(source)
        self.scenario = schema.loads_toml(self.scenario_text, f"scenario {source}")
        return url

    @property
    def limits(self) -> CommandLimits:
        """The actuators' command limits this rig's backend enforces."""
        assert self.backend.config.limits is not None
        return self.backend.config.limits

    def check_goal(self, psi_deg: Sequence[float]) -> np.ndarray:
        """``check_goal`` against this robot and backend; moving a real rig needs
        ``enable_motion``."""
        psi = check_goal(self.model, psi_deg, self.limits)
        if not (self.simulated or self.options.enable_motion):
            raise SafetyError(
                f"moving a real rig ({self.url}) needs --enable-motion as well as --psi-deg"
            )
        return psi

    def _build_backend(self) -> Backend:
        """The backend object, not opened: the URL, its query and the scenario are
        validated by its factory (a typed error naming the key) before anything starts."""
        o = self.options
        options = dict(o.backend_options)
        if options.get("config") is None:
            n = self.model.n_segments
            # with a file, its load cells; without, the range the board reports
            cal = self.calibration if o.calibration_path is not None else None
            period = ((self.scenario or {}).get("device") or {}).get("sample_period_s")
            # a simulated board set to another rate: the host expects that rate
            rates = LinkRates(n_segments=n, sample_rate_hz=1.0 / period) if period else None
            tolerance: dict[str, float] = {}
            if self.simulated and o.sim_stall_tolerance_s is not None:
                t = o.sim_stall_tolerance_s
                tolerance = {"sample_timeout_s": t, "device_heartbeat_timeout_s": t}
            options["config"] = BackendConfig(
                n_segments=n, calibration=cal, rates=rates, **tolerance
            )
        if self.simulated:
            if o.sim_clock is not None:
                options.setdefault("clock", o.sim_clock)
            if self.scenario is not None:
                options["scenario"] = self.scenario
                if self.scenario_name is not None:
                    options.setdefault("scenario_name", self.scenario_name)
        return open_backend(self.url, **options)

    # ---------------------------------------------------------------- the link
    async def open(self) -> Backend:
        """Open the link; check the calibration against this robot and board (warnings
        printed on stderr and kept in ``warnings``). Closed again if the check fails."""
        o = self.options
        try:
            await self.backend.open()  # interrupted (Ctrl-C while the board starts): closed
            self.calibration, self.warnings = calibration_for(
                self.calibration,
                o.calibration_path,
                self.base_model.digest(),
                self.backend,
                force=o.force_calibration,
            )
        except BaseException:
            await self.close()
            raise
        if o.calibration_path is None:
            # the recording says what the conversions use: the board's range
            self.calibration_text = self.calibration.to_toml()
        for line in self.warnings:
            print(f"continuum-wrench: warning: {line}", file=sys.stderr)
        return self.backend

    async def close(self) -> str:
        """Close the link: ``"ok"``, or why not (``"timeout after 5.0 s"``)."""
        if self.backend.state is LifecycleState.CLOSED:
            return "ok"
        try:
            await asyncio.wait_for(self.backend.close(), BACKEND_CLOSE_TIMEOUT_S)
        except TimeoutError:
            return f"timeout after {BACKEND_CLOSE_TIMEOUT_S} s"
        return "ok"

    @property
    def simulator(self) -> SimulatorControl | None:
        """The simulated rig's truth and loads (``Simulated`` protocol); None on hardware."""
        return simulator_of(self.backend)

    @property
    def clock(self) -> str:
        """The backend's clock: ``real``, ``virtual`` or ``paced``."""
        return self.backend.clock

    # ---------------------------------------------------------------- what runs on it
    def run_params(self, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The run parameters a recording carries: what the rig is made of, the clock and
        the board's identity (``device_info``), then ``extra``."""
        o = self.options
        return {
            "backend": o.backend_url,
            "config": str(o.config_path) if o.config_path else "reference",
            "calibration": str(o.calibration_path) if o.calibration_path else "default",
            "scenario": self.scenario_name,
            "clock": self.clock,
            "estimator": o.estimator,
            **board_params(self.backend),
            **dict(extra or {}),
        }

    def recorder(
        self,
        path: Path,
        run_params: Mapping[str, Any] | None = None,
        attachments: Mapping[str, str] | None = None,
    ) -> McapRecorder:
        """The MCAP recorder of this rig's run: robot, calibration in use, scenario text
        (``scenario.toml``) and ``run_params`` (so that the file replays and calibrates)."""
        files = dict(attachments or {})
        if self.scenario_text:
            files["scenario.toml"] = self.scenario_text
        info = RecordingInfo(
            robot_config_toml=self.robot_text,
            calibration_toml=self.calibration_text,
            run_params=self.run_params(run_params),
        )
        return McapRecorder(
            path, metadata=info, attachments=files or None, on_thread_start=leave_loop_cpu
        )

    def service(
        self,
        sinks: Sequence[Sink],
        *,
        supervisor: Supervisor | None = None,
        status: Callable[[str], None] | None = None,
    ) -> AcquisitionService:
        """The acquisition service on this rig's open backend (the truth topic when the
        backend is simulated)."""
        from continuum_wrench.daq.pipeline import make_estimator

        sim = self.simulator
        return AcquisitionService(
            self.backend,
            self.model,
            list(sinks),
            estimator=make_estimator(self.model, self.options.estimator, self.calibration),
            supervisor=supervisor,
            truth=None if sim is None else sim.truth,
            status=status,
        )

    @contextlib.contextmanager
    def host_policy(self) -> Iterator[HostPolicy]:
        """The host's policy for the run (:class:`HostPolicy`), restored on exit."""
        with HostPolicy(self.options.switch_interval_s, self.options.loop_cpu) as policy:
            yield policy
