"""The Plant protocol: what the device emulators need from the robot physics.

A plant maps the actuators' (load-side) positions to the axial force in each secondary
backbone, at a time (scenarios vary the external load over time)::

    forces_n(t_ns, actuator_positions_m) -> (3n,) float array, tau positive in compression

and may expose ``truth()`` returning a mapping with what the simulator knows and the
estimator must not (e.g. ``wrench`` (6,), ``psi`` (2n,)). A factory builds a plant for a
segment count and an optional parsed scenario TOML::

    factory(n_segments=3, scenario=None) -> Plant

The robot plant lives in ``continuum_wrench.sim_backend.truth_plant:default_plant``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from continuum_wrench.errors import BackendUnavailableError

__all__ = ["DEFAULT_PLANT", "Plant", "PlantFactory", "PlantWithTruth", "default_plant_factory"]

DEFAULT_PLANT = "continuum_wrench.sim_backend.truth_plant:default_plant"


@runtime_checkable
class Plant(Protocol):
    """Actuator positions (m) -> backbone axial forces (N) at time t_ns."""

    def forces_n(self, t_ns: int, actuator_positions_m: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class PlantWithTruth(Plant, Protocol):
    """A plant that also reports its ground truth."""

    def truth(self) -> Mapping[str, Any]: ...


PlantFactory = Callable[..., Plant]  # factory(n_segments: int, scenario: Mapping | None)


def default_plant_factory() -> PlantFactory:
    """The robot plant factory, or BackendUnavailableError if it is not installed."""
    mod_name, _, attr = DEFAULT_PLANT.partition(":")
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as exc:
        if exc.name != mod_name:
            raise
        raise BackendUnavailableError(
            f"the simulated robot plant is not installed ({DEFAULT_PLANT} not found); "
            "pass plant_factory=... to the sim backend, or install a version of "
            "continuum-wrench that ships sim_backend/truth_plant.py"
        ) from exc
    try:
        return getattr(mod, attr)
    except AttributeError as exc:
        raise BackendUnavailableError(
            f"{mod_name} has no {attr!r}: the simulated robot plant is not installed"
        ) from exc
