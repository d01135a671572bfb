"""continuum-wrench: a multi-segment continuum robot as its own six-axis force sensor.

Implements Xu & Simaan, "Intrinsic Wrench Estimation and Its Performance Index for
Multisegment Continuum Robots", IEEE T-RO 26(3), 2010. See ``continuum_wrench.estimation``.

What users import is here, loaded on first use (``import continuum_wrench`` stays cheap)::

    from continuum_wrench import RobotModel, Rig, RigOptions, open_recording

- the model: :class:`RobotModel`, :class:`Segment`, :class:`EstimateResult` (``estimation``);
- the rig (the one composition root of a run): :class:`Rig`, :class:`RigOptions` (``daq.rig``);
- the backends: :func:`open_backend`, :class:`Backend`, :class:`BackendConfig` and the
  load-cell/actuator :class:`Calibration` (``actuation``);
- recordings: :func:`open_recording`, :class:`Recording`, :class:`McapRecorder`,
  :class:`RecordingInfo` (``logging``);
- :class:`ContinuumWrenchError`, the base class of every error raised on purpose.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("continuum-wrench")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

if TYPE_CHECKING:
    from continuum_wrench.actuation.backend import Backend, BackendConfig
    from continuum_wrench.actuation.registry import open_backend
    from continuum_wrench.actuation.units import Calibration
    from continuum_wrench.daq.rig import Rig, RigOptions
    from continuum_wrench.errors import ContinuumWrenchError
    from continuum_wrench.estimation import EstimateResult, RobotModel, Segment
    from continuum_wrench.logging import McapRecorder, Recording, RecordingInfo, open_recording

#: public name -> the module that defines it (imported by ``__getattr__`` on first use)
_LAZY = {
    "Backend": "continuum_wrench.actuation.backend",
    "BackendConfig": "continuum_wrench.actuation.backend",
    "Calibration": "continuum_wrench.actuation.units",
    "ContinuumWrenchError": "continuum_wrench.errors",
    "EstimateResult": "continuum_wrench.estimation",
    "McapRecorder": "continuum_wrench.logging",
    "Recording": "continuum_wrench.logging",
    "RecordingInfo": "continuum_wrench.logging",
    "Rig": "continuum_wrench.daq.rig",
    "RigOptions": "continuum_wrench.daq.rig",
    "RobotModel": "continuum_wrench.estimation",
    "Segment": "continuum_wrench.estimation",
    "open_backend": "continuum_wrench.actuation.registry",
    "open_recording": "continuum_wrench.logging",
}

__all__ = [
    "Backend",
    "BackendConfig",
    "Calibration",
    "ContinuumWrenchError",
    "EstimateResult",
    "McapRecorder",
    "Recording",
    "RecordingInfo",
    "Rig",
    "RigOptions",
    "RobotModel",
    "Segment",
    "__version__",
    "open_backend",
    "open_recording",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once: later look-ups do not come here
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
