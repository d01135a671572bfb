"""The truth plant a scenario selects: ``[plant] model`` = "arc" (:mod:`.plant`, the
default), "cosserat" (:mod:`.cosserat_plant`, Cosserat-rod statics, its own keys) or "rods"
(:mod:`.rods` in the same plant: every backbone its own rod, discrete disks).

This module sits above both plants (the Cosserat plant reuses the arc plant's loads,
friction and truth robot), so that neither imports the other's factory. The Cosserat
plant is imported only when a scenario asks for it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from continuum_wrench.sim_backend.plant import RobotPlant, arc_options, plant_table

if TYPE_CHECKING:
    from continuum_wrench.sim_backend.cosserat_plant import CosseratPlant

__all__ = ["check_plant_scenario", "default_plant", "plant_from_scenario"]


def check_plant_scenario(n_segments: int, scenario: Mapping[str, Any]) -> None:
    """Validate the tables of a scenario the default truth plants read (``[plant]`` and
    ``[[load]]``) without building the plant: a typed error naming the key otherwise."""
    model, _, _ = plant_table(scenario)
    if model == "cosserat":
        from continuum_wrench.sim_backend.cosserat_plant import cosserat_options

        cosserat_options(n_segments, scenario)
    elif model == "rods":
        from continuum_wrench.sim_backend.cosserat_plant import rods_options

        rods_options(n_segments, scenario)
    else:
        arc_options(n_segments, scenario)


def plant_from_scenario(
    n_segments: int, scenario: Mapping[str, Any] | None
) -> RobotPlant | CosseratPlant:
    """Build the truth plant from a scenario mapping (its ``[plant]`` and ``[[load]]``).

    ``[plant] model`` selects it: "arc" (default, :class:`.plant.RobotPlant`),
    "cosserat" (``sim_backend.cosserat_plant``: Cosserat-rod statics, its own keys) or
    "rods" (the same plant on ``sim_backend.rods``: every backbone its own rod).
    """
    scenario = scenario or {}
    model, _, _ = plant_table(scenario)
    if model == "cosserat":
        from continuum_wrench.sim_backend.cosserat_plant import cosserat_plant_from_scenario

        return cosserat_plant_from_scenario(n_segments, scenario)
    if model == "rods":
        from continuum_wrench.sim_backend.cosserat_plant import rods_plant_from_scenario

        return rods_plant_from_scenario(n_segments, scenario)
    opts = arc_options(n_segments, scenario)
    return RobotPlant(opts.pop("robot"), opts.pop("loads"), **opts)


def default_plant(
    n_segments: int = 3, scenario: Mapping[str, Any] | None = None
) -> RobotPlant | CosseratPlant:
    """Plant factory used by ``sim://`` and ``sim+serial://`` (see ``devices.protocol``)."""
    return plant_from_scenario(n_segments, scenario)
