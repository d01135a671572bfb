"""The per-sample estimate: one pure function shared by the live loop and replay.

    counts --(calibration)--> forces --+
    actuator positions --(eq. 10^-1)--> psi --+--> estimate_wrench (eqs. 16/17, 22)

Same inputs, same bits: replay calls exactly this with the recorded counts and positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import InputError

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CycleEstimate:
    """What one sample yields (SI; wrench on the robot in {b1})."""

    psi: Array  # (2n,)
    force_n: Array  # (3,)
    torque_nm: Array  # (3,)
    valid: bool
    condition: float
    force_bound_n: float
    moment_bound_nm: float
    chi: float
    configuration_ok: bool  # False when the positions map outside the bend limits


class Estimator:
    """``(positions_m, forces_n) -> CycleEstimate`` for one robot model.

    psi and chi depend only on the actuator positions, so they are cached on them (the
    cache never changes a result: it stores what the same computation returned).
    """

    def __init__(self, model: Any) -> None:
        self.model = model
        self._key: bytes | None = None
        self._psi: Array | None = None
        self._chi = math.nan
        self._ok = True

    def _configuration(self, positions_m: Array) -> tuple[Array, float, bool]:
        key = positions_m.tobytes()
        if key != self._key:
            try:
                psi = self.model.configuration(positions_m)
                ok = True
            except InputError:  # bend outside the limits: report, estimate at the limit
                psi = self._clamped(positions_m)
                ok = False
            self._chi = float(self.model.performance_index(psi))
            self._key, self._psi, self._ok = key, psi, ok
        assert self._psi is not None
        return self._psi, self._chi, self._ok

    def _clamped(self, positions_m: Array) -> Array:
        """psi with every bend clipped to its segment's limit (for an OutOfRange pose)."""
        from dataclasses import replace

        loose = replace(
            self.model,
            segments=tuple(replace(s, bend_limit_rad=math.inf) for s in self.model.segments),
        )
        psi = loose.configuration(positions_m)
        lim = np.array([s.bend_limit_rad for s in self.model.segments])
        psi[0::2] = np.clip(psi[0::2], np.pi / 2 - lim, np.pi / 2 + lim)
        return psi

    def __call__(self, positions_m: Array, forces_n: Array) -> CycleEstimate:
        psi, chi, ok = self._configuration(np.asarray(positions_m, dtype=np.float64))
        res = self.model.estimate_wrench(psi, np.asarray(forces_n, dtype=np.float64))
        fb, mb = res.error_bound()
        w = res.wrench
        return CycleEstimate(
            psi,
            w[:3],
            w[3:],
            bool(res.valid) and ok,
            float(res.condition),
            float(fb),
            float(mb),
            chi,
            ok,
        )
