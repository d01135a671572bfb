"""continuum-wrench: a multi-segment continuum robot as its own six-axis force sensor.

Implements Xu & Simaan, "Intrinsic Wrench Estimation and Its Performance Index for
Multisegment Continuum Robots", IEEE T-RO 26(3), 2010. See ``continuum_wrench.estimation``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("continuum-wrench")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
