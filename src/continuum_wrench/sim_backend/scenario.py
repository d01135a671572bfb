"""Validation of a whole scenario (the TOML file behind ``--scenario`` / ``?scenario=``),
and the device model built from one (:func:`build_model`, in this process or the board's).

A scenario configures the simulated rig: ``[device]`` (``DeviceConfig``), ``[faults]``
(``FaultPlan``), ``[plant]`` and ``[[load]]`` (the truth plant, ``sim_backend.plant``).
It is checked as strictly as a robot file, when it is loaded and before any process starts:
unknown tables and keys, wrong types, values out of range and indices of channels or
actuators the board does not have are typed errors (``errors.ConfigError``) that name the
file, the table and the key, e.g.::

    scenario demo.toml: [faults] stuck_channels[0] = 99: no such load-cell channel (0..8)

With a custom plant factory (``plant_factory=``) the tables other than ``[device]`` and
``[faults]`` belong to that factory and are passed to it unchecked.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from continuum_wrench.errors import BadValueError, ConfigError, InputError, UnknownKeyError
from continuum_wrench.sim_backend.devices.faults import FaultPlan
from continuum_wrench.sim_backend.devices.model import DeviceConfig, DeviceModel
from continuum_wrench.sim_backend.devices.protocol import PlantFactory, default_plant_factory

__all__ = ["SCENARIO_TABLES", "build_model", "check_tables", "validate_scenario"]

#: the top-level tables of a scenario for the default plant, and what each must be
SCENARIO_TABLES: dict[str, str] = {
    "device": "a table",
    "faults": "a table",
    "plant": "a table",
    "load": "an array of tables ([[load]])",
}


def check_tables(scenario: Mapping[str, Any]) -> None:
    """Only the known top-level tables, each of the right kind."""
    if not isinstance(scenario, Mapping):
        raise BadValueError(f"a scenario must be a table, got {type(scenario).__name__}")
    for key, value in scenario.items():
        if key not in SCENARIO_TABLES:
            known = ", ".join(f"[{k}]" for k in SCENARIO_TABLES)
            raise UnknownKeyError(f"unknown table or key [{key}]; a scenario has {known}")
        if key == "load":
            ok = isinstance(value, list) and all(isinstance(t, Mapping) for t in value)
        else:
            ok = isinstance(value, Mapping)
        if not ok:
            raise BadValueError(f"[{key}] must be {SCENARIO_TABLES[key]}, got {value!r}")


def validate_scenario(
    scenario: Mapping[str, Any],
    n_segments: int,
    *,
    name: str | None = None,
    plant: bool = True,
    plant_model: str | None = None,
) -> dict[str, Any]:
    """Check every table of ``scenario`` for a board of ``n_segments``; returns a copy.

    ``name`` (the file) prefixes the messages; ``plant=False`` (a custom plant factory)
    checks only ``[device]`` and ``[faults]``; ``plant_model`` is the URL's ``plant=``,
    which overrides the ``[plant] model`` key.
    """
    prefix = "scenario" + (f" {name}" if name else "") + ": "
    try:
        if not isinstance(scenario, Mapping):
            raise BadValueError(f"a scenario must be a table, got {type(scenario).__name__}")
        if plant:
            check_tables(scenario)
        device = DeviceConfig.from_mapping(scenario.get("device", {}), n_segments=n_segments)
        FaultPlan.from_mapping(scenario.get("faults", {}), n_channels=device.n_channels)
        if plant:
            from continuum_wrench.sim_backend.truth_plant import check_plant_scenario

            checked: Mapping[str, Any] = scenario
            if plant_model is not None:
                table = dict(scenario.get("plant") or {})
                checked = {**scenario, "plant": {**table, "model": plant_model}}
            check_plant_scenario(n_segments, checked)
    except (ConfigError, InputError) as exc:
        msg = str(exc).removeprefix("scenario ").removeprefix("scenario: ")
        raise type(exc)(prefix + msg) from exc
    return dict(scenario)


def build_model(
    n_segments: int,
    *,
    plant_factory: PlantFactory | None = None,
    device_config: DeviceConfig | None = None,
    faults: FaultPlan | None = None,
    scenario: Mapping[str, Any] | None = None,
    seed: int | None = None,
) -> DeviceModel:
    """A device model with its plant, from explicit objects and / or a scenario mapping
    (the board's own process builds its model here too, from the same arguments)."""
    scenario = dict(scenario or {})
    if plant_factory is None:
        try:
            check_tables(scenario)
        except ConfigError as exc:
            raise type(exc)(f"scenario: {exc}") from exc
    if device_config is None:
        overrides: dict[str, Any] = {"n_segments": n_segments}
        if seed is not None:
            overrides["seed"] = seed
        device_config = DeviceConfig.from_mapping(scenario.get("device", {}), **overrides)
    if faults is None:
        faults = FaultPlan.from_mapping(
            scenario.get("faults", {}), n_channels=device_config.n_channels
        )
    factory = plant_factory or default_plant_factory()
    plant = factory(n_segments=device_config.n_segments, scenario=scenario or None)
    return DeviceModel(device_config, plant, faults)
