"""``sim://`` and ``sim+serial://``: the real CAN / serial drivers against simulated devices.

The host side is the unchanged :class:`CanBackend` / :class:`SerialBackend`; opening the
backend starts the device emulator (a thread with its own clock) on a private virtual
CAN channel or behind a fresh pseudo-terminal, and closing it stops the emulator.

URL query keys: ``segments`` (n), ``seed``, ``scenario`` (path of a scenario TOML whose
``[device]`` and ``[faults]`` tables configure the emulator; the whole file goes to the
plant factory), ``baud`` (sim+serial, default 1000000, also paces the simulated board),
``fd`` (sim). Keyword options: ``plant_factory``, ``device_config``, ``faults``,
``scenario`` (a mapping), ``config`` (BackendConfig), ``clock_ns``, ``record_samples``.
"""

from __future__ import annotations

import time
import tomllib
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from continuum_wrench.actuation.backend import BackendConfig, ClockNs
from continuum_wrench.actuation.can_backend import CanBackend
from continuum_wrench.actuation.serial_backend import SerialBackend
from continuum_wrench.errors import (
    BackendStateError,
    BadValueError,
    ConfigError,
    UnknownKeyError,
)
from continuum_wrench.sim_backend.devices.can_device import CanDeviceEmulator
from continuum_wrench.sim_backend.devices.emulator import DeviceEmulator
from continuum_wrench.sim_backend.devices.faults import FaultPlan
from continuum_wrench.sim_backend.devices.model import DeviceConfig, DeviceModel
from continuum_wrench.sim_backend.devices.protocol import PlantFactory, default_plant_factory
from continuum_wrench.sim_backend.devices.serial_device import SerialDeviceEmulator

__all__ = [
    "SimCanBackend",
    "SimSerialBackend",
    "SimulatorHandle",
    "build_model",
    "load_scenario",
    "sim_can_backend",
    "sim_serial_backend",
]


def load_scenario(path: str | Path) -> dict[str, Any]:
    """Parse a scenario TOML file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"cannot read scenario {path}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise BadValueError(f"scenario {path}: {exc}") from exc


def build_model(
    n_segments: int,
    *,
    plant_factory: PlantFactory | None = None,
    device_config: DeviceConfig | None = None,
    faults: FaultPlan | None = None,
    scenario: Mapping[str, Any] | None = None,
    seed: int | None = None,
) -> DeviceModel:
    """A device model with its plant, from explicit objects and / or a scenario mapping."""
    scenario = dict(scenario or {})
    if device_config is None:
        overrides: dict[str, Any] = {"n_segments": n_segments}
        if seed is not None:
            overrides["seed"] = seed
        device_config = DeviceConfig.from_mapping(scenario.get("device", {}), **overrides)
    if faults is None:
        faults = FaultPlan.from_mapping(scenario.get("faults", {}))
    factory = plant_factory or default_plant_factory()
    plant = factory(n_segments=device_config.n_segments, scenario=scenario or None)
    return DeviceModel(device_config, plant, faults)


class SimulatorHandle:
    """What a simulated rig offers beyond the wire protocol: its truth and its loads.

    ``backend.simulator`` on every simulated backend. Real hardware has no such handle, so
    code that needs it (an automatic bench run, the truth topic) checks for it.
    """

    def __init__(self, backend: _SimMixin) -> None:
        self._backend = backend

    def _plant(self) -> Any:
        emu = self._backend.emulator
        if emu is None:
            raise BackendStateError("the simulated rig is not running: open the backend first")
        return emu.model.plant

    def truth(self) -> Mapping[str, Any] | None:
        """The plant's ground truth (``wrench``, ``psi``, ...), None before the first sample."""
        emu = self._backend.emulator
        fn = getattr(getattr(emu, "model", None), "plant", None)
        get = getattr(fn, "truth", None)
        return get() if callable(get) else None

    def set_loads(self, tables: Sequence[Mapping[str, Any]]) -> None:
        """Replace the external loads now (scenario ``[[load]]`` tables; times count from now)."""
        plant = self._plant()
        setter = getattr(plant, "set_loads", None)
        if not callable(setter):
            raise BackendStateError(f"the plant {type(plant).__name__} cannot change its loads")
        setter(list(tables))


class _SimMixin:
    emulator: DeviceEmulator | None

    @property
    def simulator(self) -> SimulatorHandle:
        """Run-time access to the simulated rig's truth and loads."""
        return SimulatorHandle(self)

    def _model(self) -> DeviceModel:
        o = self._sim_options  # type: ignore[attr-defined]
        return build_model(self.config.n_segments, **o)  # type: ignore[attr-defined]


class SimCanBackend(_SimMixin, CanBackend):
    """CanBackend on a private virtual channel with the simulated rig on it."""

    def __init__(
        self,
        *,
        config: BackendConfig | None = None,
        clock_ns: ClockNs = time.monotonic_ns,
        fd: bool = False,
        record_samples: bool = False,
        emulator_options: Mapping[str, Any] | None = None,
        **sim_options: Any,
    ) -> None:
        channel = f"sim-{uuid.uuid4().hex[:12]}"
        super().__init__("virtual", channel, fd=fd, config=config, clock_ns=clock_ns)
        self.url = f"sim://?channel={channel}"
        self._sim_options = sim_options
        self._record = record_samples
        self._emu_options = dict(emulator_options or {})
        self.emulator: CanDeviceEmulator | None = None

    async def _open_link(self) -> None:
        model = self._model()
        self.emulator = CanDeviceEmulator(
            model, self.channel, fd=self.fd, record_samples=self._record, **self._emu_options
        )
        self.emulator.start()
        await super()._open_link()

    async def _close_link(self) -> None:
        try:
            await super()._close_link()
        finally:
            if self.emulator is not None:
                self.emulator.stop()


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
        **sim_options: Any,
    ) -> None:
        super().__init__("<pty>", baud=baud, config=config, clock_ns=clock_ns)
        self.url = f"sim+serial://?baud={baud}"
        self._sim_options = sim_options
        self._record = record_samples
        self._emu_options = dict(emulator_options or {})
        self.emulator: SerialDeviceEmulator | None = None

    async def _open_link(self) -> None:
        model = self._model()
        self.emulator = SerialDeviceEmulator(
            model, baud=self.baud, record_samples=self._record, **self._emu_options
        )
        self.port = self.emulator.path
        self.emulator.start()
        try:
            await super()._open_link()
        except BaseException:
            self.emulator.stop()
            raise

    async def _close_link(self) -> None:
        try:
            await super()._close_link()
        finally:
            if self.emulator is not None:
                self.emulator.stop()


_SIM_KEYS = {"segments", "seed", "scenario", "baud", "fd"}


def _common(url: str, query: dict[str, str], options: dict[str, Any]) -> dict[str, Any]:
    unknown = set(query) - _SIM_KEYS
    if unknown:
        raise UnknownKeyError(f"{url}: unknown URL query key(s) {sorted(unknown)}")
    try:
        n = int(query.get("segments", 3))
        seed = int(query["seed"]) if "seed" in query else None
    except ValueError as exc:
        raise BadValueError(f"{url}: {exc}") from exc
    if "scenario" in query and "scenario" not in options:
        options["scenario"] = load_scenario(query["scenario"])
    scenario = options.get("scenario") or {}
    # Validate the tables this layer owns now, not at open(): unknown keys fail early.
    FaultPlan.from_mapping(scenario.get("faults", {}))
    DeviceConfig.from_mapping(scenario.get("device", {}), n_segments=n)
    if seed is not None:
        options.setdefault("seed", seed)
    if "config" not in options or options["config"] is None:
        options["config"] = BackendConfig(n_segments=n)
    return options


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
