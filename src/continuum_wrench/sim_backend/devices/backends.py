"""``sim://`` and ``sim+serial://``: the real CAN / serial drivers against simulated devices.

The host side is the unchanged :class:`CanBackend` / :class:`SerialBackend`. Opening the
backend starts the simulated board (a device emulator with its own clock) and closing it
stops the board. Where the board runs:

- by default in a child process (``board_process``), as a real board runs on its own
  processor: CAN over an ``AF_UNIX`` socket pair (python-can interface ``socketpair``,
  ``actuation.socketpair_bus``: no address, reachable by the two processes only), serial
  behind the pseudo-terminal the child opens;
- in this process (``process=0``, or automatically when ``plant_factory``,
  ``record_samples`` or ``emulator_options`` ask for objects that live here): CAN over a
  private python-can virtual channel, serial behind a pty, the emulator on ``.emulator``.

Either way ``backend.simulator`` gives the truth and run-time loads (:class:`SimulatorHandle`).

URL query keys: ``segments`` (n), ``seed``, ``scenario`` (path of a scenario TOML whose
``[device]`` and ``[faults]`` tables configure the emulator; the whole file goes to the
plant factory), ``baud`` (sim+serial, default 1000000, also paces the simulated board),
``fd`` (sim), ``process`` (1 = child process, the default; 0 = this process), ``plant``
(``arc``, the quasi-static default, ``cosserat`` or ``rods``: sets the scenario's ``[plant]
model``; docs/cosserat.md), ``hole_fit`` (0..1, with ``plant=cosserat``: the physically
valid Cosserat model with the torsional stiffness of loose (0) to tight (1) disk holes;
``plant=rods``: 1 tight holes, the default, or 0 loose; sets ``[plant] hole_fit``),
``clock`` (``real``: the board keeps its own 1 kHz; ``virtual``: the board runs in lockstep
with the host, tick by tick as the host reads its samples, so that results do not depend on
how busy the machine is; ``paced``: lockstep, but never faster than the wall clock, for
live use such as teleoperation; see ``emulator`` and
``actuation.backend``). Keyword options: ``plant_factory``, ``device_config``,
``faults``, ``scenario`` (a mapping), ``config`` (BackendConfig), ``clock_ns``,
``record_samples``, ``emulator_options``, ``in_process``, ``clock`` (the default when the
URL has none; otherwise the environment's ``CONTINUUM_WRENCH_SIM_CLOCK``, else ``real``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from continuum_wrench import schema
from continuum_wrench.actuation.backend import BackendConfig, ClockNs
from continuum_wrench.actuation.can_backend import CanBackend
from continuum_wrench.actuation.serial_backend import SerialBackend
from continuum_wrench.actuation.socketpair_bus import INTERFACE as SOCKETPAIR
from continuum_wrench.actuation.socketpair_bus import socket_pair
from continuum_wrench.errors import (
    BackendStateError,
    BadValueError,
    UnknownKeyError,
)
from continuum_wrench.sim_backend.devices.board_process import BoardProcess
from continuum_wrench.sim_backend.devices.can_device import CanDeviceEmulator
from continuum_wrench.sim_backend.devices.emulator import CLOCKS, DeviceEmulator, prepared_loads
from continuum_wrench.sim_backend.devices.model import DeviceModel
from continuum_wrench.sim_backend.devices.serial_device import SerialDeviceEmulator
from continuum_wrench.sim_backend.scenario import build_model, validate_scenario

__all__ = [
    "SimCanBackend",
    "SimSerialBackend",
    "SimulatorHandle",
    "build_model",
    "load_scenario",
    "sim_can_backend",
    "sim_serial_backend",
]


#: truth plants ``plant=`` selects (the scenario's ``[plant] model``)
PLANT_MODELS = ("arc", "cosserat", "rods")
#: the plants whose disks ``hole_fit=`` describes (docs/cosserat.md)
HOLE_FIT_PLANTS = ("cosserat", "rods")
#: the board in its own process sleeps to each deadline with only a short spin: it has a
#: core of its own, and a long spin would take CPU from the host on a 2-core machine
CHILD_SPIN_S = 50e-6
#: the environment variable that sets the simulator's default clock (the test suite sets
#: ``virtual``; a URL's ``clock=`` and a command's own default win over it)
CLOCK_ENV = "CONTINUUM_WRENCH_SIM_CLOCK"


def load_scenario(
    path: str | Path, n_segments: int | None = None, *, plant: bool = True
) -> dict[str, Any]:
    """Parse a scenario TOML file; with ``n_segments``, validate it for a board of that size
    (``sim_backend.scenario.validate_scenario``: every table, key and index, by name)."""
    data = schema.load_toml(path, "scenario")
    if n_segments is not None:
        validate_scenario(data, n_segments, name=str(path), plant=plant)
    return data


class SimulatorHandle:
    """What a simulated rig offers beyond the wire protocol: its truth and its loads.

    ``backend.simulator`` on every simulated backend, whether the board runs in a child
    process (the default) or in this one. Real hardware has no such handle, so code that
    needs it (an automatic bench run, the truth topic) checks for it.
    """

    def __init__(self, backend: _SimMixin) -> None:
        self._backend = backend

    def truth(self) -> Mapping[str, Any] | None:
        """The plant's ground truth (``wrench``, ``psi``, ...), None before the first tick.

        Read it, do not change it: a board in its own process hands out the same read-only
        arrays until it publishes a newer truth (copy what you keep and modify)."""
        board = self._backend.board
        if board is not None:
            return board.truth()
        emu = self._backend.emulator
        get = getattr(getattr(getattr(emu, "model", None), "plant", None), "truth", None)
        return get() if callable(get) else None

    def set_loads(self, tables: Sequence[Mapping[str, Any]]) -> None:
        """Replace the external loads now (scenario ``[[load]]`` tables; times count from now).

        Bad tables raise a typed error naming the key, and change nothing.
        """
        # on a lockstep clock the loads change at the first tick the host has not granted
        # (DeviceEmulator.at_host_tick): the same tick on every run of the same commands
        lockstep = getattr(self._backend, "lockstep", None)
        at = None if lockstep is None else lockstep.granted + 1
        board = self._backend.board
        if board is not None:
            board.set_loads(tables, at)
            return
        emu = self._backend.emulator
        if emu is None:
            raise BackendStateError("the simulated rig is not running: open the backend first")
        emu.at_host_tick(at, prepared_loads(emu.model.plant, [dict(t) for t in tables]))

    def inject(self, kind: str, *args: Any) -> None:
        """Inject a board fault now (see ``DeviceModel.inject``)."""
        self._call("inject", kind, *args)

    def disconnect(self) -> None:
        """Unplug the simulated board now."""
        self._call("disconnect")

    def _call(self, cmd: str, *args: Any) -> Any:
        board = self._backend.board
        if board is not None:
            return board.call(cmd, *args)
        emu = self._backend.emulator
        if emu is None:
            raise BackendStateError("the simulated rig is not running: open the backend first")
        return getattr(emu, cmd)(*args)


class _SimMixin:
    """What the CAN and the serial simulated backends share: the board's settings, where it
    runs (this process or its own), its clock, and its start and stop around the link."""

    emulator: DeviceEmulator | None
    board: BoardProcess | None

    def _init_sim(
        self,
        sim_options: dict[str, Any],
        record_samples: bool,
        emulator_options: Mapping[str, Any] | None,
        in_process: bool | None,
    ) -> None:
        self._sim_options = sim_options
        self._record = record_samples
        self._emu_options = dict(emulator_options or {})
        self.in_process = _in_process(in_process, record_samples, self._emu_options, sim_options)
        self.emulator = None
        self.board = None

    @property
    def simulator(self) -> SimulatorHandle:
        """Run-time access to the simulated rig's truth and loads."""
        return SimulatorHandle(self)

    @property
    def fault_hint(self) -> str:
        """The simulated board lives with this backend: no other process can reach it."""
        return (
            "clear it first with reset_fault() on this backend (teleop: the console's "
            "reset); the next run's simulated board starts without it"
        )

    def _model(self) -> DeviceModel:
        o = self._sim_options  # type: ignore[attr-defined]
        return build_model(self.config.n_segments, **o)  # type: ignore[attr-defined]

    def _start_emulator(
        self, emulator_cls: Callable[..., DeviceEmulator], *args: Any, **kwargs: Any
    ) -> DeviceEmulator:
        """The board in this process: ``emulator_cls(model, *args, **kwargs)`` with this
        backend's recording, clock and emulator options, started."""
        self.emulator = emulator_cls(
            self._model(),
            *args,
            record_samples=self._record,
            **kwargs,
            **{"clock": self.clock, **self._emu_options},  # type: ignore[attr-defined]
        )
        self.emulator.start()
        return self.emulator

    def _board_process(self, kind: str, **kwargs: Any) -> BoardProcess:
        """The board in its own process (not started): ``kind`` "can" or "serial"."""
        return BoardProcess(
            kind,
            self.config.n_segments,  # type: ignore[attr-defined]
            self._sim_options,
            {"spin_s": CHILD_SPIN_S, "clock": self.clock},  # type: ignore[attr-defined]
            **kwargs,
        )

    def _set_clock(self, clock: str) -> None:
        if clock not in CLOCKS:
            raise BadValueError(
                f"simulator clock must be one of {', '.join(CLOCKS)}, got {clock!r}"
            )
        if clock != "real":
            paced = clock == "paced"
            self._use_lockstep(paced=paced)  # type: ignore[attr-defined]
            sep = "&" if "?" in self.url else "?"  # type: ignore[has-type]
            self.url = f"{self.url}{sep}clock={clock}"  # type: ignore[has-type]

    def _stop_board(self) -> None:
        if self.emulator is not None:
            self.emulator.stop()
        if self.board is not None:
            self.board.stop()
            self.board = None

    async def _close_link(self) -> None:
        try:
            await super()._close_link()  # type: ignore[misc]
        finally:
            self._stop_board()

    async def _start_board(self, board: BoardProcess) -> dict[str, Any]:
        """Start ``board`` in a thread; if that is cancelled (Ctrl-C while it starts) or
        fails, wait for the thread (it may still be handing descriptors to the fork server)
        and stop what it started, so that no board outlives an open that did not finish."""
        self.board = board
        start = asyncio.ensure_future(asyncio.to_thread(board.start))
        try:
            return await asyncio.shield(start)
        except BaseException:
            with contextlib.suppress(BaseException):
                await asyncio.wait({start})
            self._stop_board()
            raise


def _in_process(in_process: bool | None, record: bool, emu: Mapping[str, Any], sim: Any) -> bool:
    """Auto: the board runs in this process only when asked for something that needs it."""
    if in_process is not None:
        return in_process
    return bool(record or emu or sim.get("plant_factory"))


class SimCanBackend(_SimMixin, CanBackend):
    """CanBackend with the simulated rig on a private bus (see the module docstring)."""

    def __init__(
        self,
        *,
        config: BackendConfig | None = None,
        clock_ns: ClockNs = time.monotonic_ns,
        fd: bool = False,
        record_samples: bool = False,
        emulator_options: Mapping[str, Any] | None = None,
        in_process: bool | None = None,
        clock: str = "real",
        **sim_options: Any,
    ) -> None:
        self._init_sim(sim_options, record_samples, emulator_options, in_process)
        if self.in_process:
            channel = f"sim-{uuid.uuid4().hex[:12]}"
            super().__init__("virtual", channel, fd=fd, config=config, clock_ns=clock_ns)
            self.url = f"sim://?channel={channel}&process=0"
        else:
            # one AF_UNIX socket pair is the bus: this end for the host, the other for the
            # board's process (socketpair_bus: reachable by these two processes only)
            super().__init__(
                SOCKETPAIR, "-1", fd=fd, config=config, clock_ns=clock_ns, bus_kwargs={"fd": fd}
            )
            self.url = "sim://"
        self._set_clock(clock)

    async def _open_link(self) -> None:
        if self.in_process:
            self._start_emulator(CanDeviceEmulator, self.channel, fd=self.fd)
        else:
            host_end, board_end = socket_pair()
            self.channel = str(host_end.detach())  # the host's bus owns it from here on
            try:
                board = self._board_process("can", bus_fd=board_end.fileno(), fd=self.fd)
                await self._start_board(board)
            except BaseException:
                os.close(int(self.channel))
                raise
            finally:
                board_end.close()  # the board's process has its own copy
        try:
            await super()._open_link()
        except BaseException:
            if not self.in_process and self._bus is None:
                with contextlib.suppress(OSError):
                    os.close(int(self.channel))
            self._stop_board()
            raise


class SimSerialBackend(_SimMixin, SerialBackend):
    """SerialBackend on a pseudo-terminal with the simulated board behind it."""

    def __init__(
        self,
        *,
        baud: int = 1_000_000,
        config: BackendConfig | None = None,
        clock_ns: ClockNs = time.monotonic_ns,
        record_samples: bool = False,
        emulator_options: Mapping[str, Any] | None = None,
        in_process: bool | None = None,
        clock: str = "real",
        **sim_options: Any,
    ) -> None:
        super().__init__("<pty>", baud=baud, config=config, clock_ns=clock_ns)
        self._init_sim(sim_options, record_samples, emulator_options, in_process)
        self.url = f"sim+serial://?baud={baud}" + ("&process=0" if self.in_process else "")
        self._set_clock(clock)

    async def _open_link(self) -> None:
        if self.in_process:
            emulator = self._start_emulator(SerialDeviceEmulator, baud=self.baud)
            self.port = emulator.path  # type: ignore[attr-defined]
        else:
            board = self._board_process("serial", baud=self.baud)
            info = await self._start_board(board)
            self.port = info["path"]
        try:
            await super()._open_link()
        except BaseException:
            self._stop_board()
            raise


_SIM_KEYS = {
    "segments",
    "seed",
    "scenario",
    "baud",
    "fd",
    "process",
    "plant",
    "hole_fit",
    "clock",
}


def _check_url(url: str) -> None:
    """``sim://`` / ``sim+serial://`` with nothing between ``//`` and ``?``: a URL such as
    ``sim:``, ``sim:/`` or ``sim://x`` is a typo, not the default rig."""
    parts = urlsplit(url)
    if (
        not url.lower().startswith(f"{parts.scheme}://")
        or parts.netloc
        or parts.path
        or parts.fragment
    ):
        raise BadValueError(
            f"malformed simulator URL {url!r}: write {parts.scheme}:// with options after "
            f"'?' only (e.g. {parts.scheme}://?segments=3)"
        )


def _common(url: str, query: dict[str, str], options: dict[str, Any]) -> dict[str, Any]:
    _check_url(url)
    unknown = set(query) - _SIM_KEYS
    if unknown:
        raise UnknownKeyError(f"{url}: unknown URL query key(s) {sorted(unknown)}")
    try:
        n = int(query.get("segments", 3))
        seed = int(query["seed"]) if "seed" in query else None
    except ValueError as exc:
        raise BadValueError(f"{url}: {exc}") from exc
    if not 1 <= n <= 16:
        raise BadValueError(f"{url}: segments must be 1..16, got {n}")
    if seed is not None and seed < 0:
        raise BadValueError(f"{url}: seed must be >= 0, got {seed}")
    config = options.get("config")
    if config is not None:
        n = config.n_segments  # the board the host expects (the robot's segment count)
    # the name of a scenario given as a mapping, for the errors (the rig passes it)
    scenario_name: str | None = options.pop("scenario_name", None)
    if "scenario" in query and "scenario" not in options:
        scenario_name = query["scenario"]
        options["scenario"] = load_scenario(scenario_name)
    if "plant" in query:
        kind = query["plant"]
        if kind not in PLANT_MODELS:
            raise BadValueError(
                f"{url}: plant must be one of {', '.join(PLANT_MODELS)}, got {kind!r}"
            )
        scenario = dict(options.get("scenario") or {})
        scenario["plant"] = {**dict(scenario.get("plant") or {}), "model": kind}
        options["scenario"] = scenario
    if "hole_fit" in query:
        options["scenario"] = _with_hole_fit(url, query["hole_fit"], options.get("scenario"))
    # Validate the whole scenario now, not at open() in the board's process: a bad table,
    # key or index fails before anything starts (sim_backend.scenario)
    from continuum_wrench.sim_backend.scenario import validate_scenario

    validate_scenario(
        options.get("scenario") or {},
        n,
        name=scenario_name,
        plant=options.get("plant_factory") is None,
    )
    if seed is not None:
        options.setdefault("seed", seed)
    if "process" in query:
        flag = query["process"].lower()
        if flag not in ("0", "1", "true", "false", "yes", "no"):
            raise BadValueError(f"{url}: process must be 0 or 1, got {query['process']!r}")
        options.setdefault("in_process", flag in ("0", "false", "no"))
    if "clock" in query:
        options["clock"] = query["clock"].lower()
    elif options.get("clock") is None:
        options["clock"] = os.environ.get(CLOCK_ENV, "real").strip().lower() or "real"
    if options["clock"] not in CLOCKS:
        where = f"{url}: clock" if "clock" in query else f"{CLOCK_ENV}"
        raise BadValueError(f"{where} must be one of {', '.join(CLOCKS)}, got {options['clock']!r}")
    if "config" not in options or options["config"] is None:
        options["config"] = BackendConfig(n_segments=n)
    return options


def _with_hole_fit(url: str, text: str, scenario: Mapping[str, Any] | None) -> dict[str, Any]:
    """The scenario with ``[plant] hole_fit`` from the URL (a number in [0, 1], for the
    plants that have disks: ``cosserat`` and ``rods``)."""
    scenario = dict(scenario or {})
    table = dict(scenario.get("plant") or {})
    kind = table.get("model", "arc")
    if kind not in HOLE_FIT_PLANTS:
        raise BadValueError(
            f"{url}: hole_fit needs plant={' or plant='.join(HOLE_FIT_PLANTS)}, "
            f"the {kind!r} plant has no disk holes"
        )
    try:
        fit = float(text)
    except ValueError:
        fit = math.nan
    if not (math.isfinite(fit) and 0.0 <= fit <= 1.0):
        raise BadValueError(f"{url}: hole_fit must be a number in [0, 1], got {text!r}")
    table["hole_fit"] = fit
    scenario["plant"] = table
    return scenario


def sim_can_backend(url: str, query: dict[str, str], **options: Any) -> SimCanBackend:
    """Factory for ``sim://`` URLs (see the module docstring)."""
    options = _common(url, query, options)
    fd = query.get("fd", "0").lower() in ("1", "true", "yes")
    return SimCanBackend(fd=fd, **options)


def sim_serial_backend(url: str, query: dict[str, str], **options: Any) -> SimSerialBackend:
    """Factory for ``sim+serial://`` URLs (see the module docstring)."""
    options = _common(url, query, options)
    try:
        baud = int(float(query.get("baud", 1_000_000)))
    except ValueError as exc:
        raise BadValueError(f"{url}: baud {query['baud']!r}") from exc
    return SimSerialBackend(baud=baud, **options)
