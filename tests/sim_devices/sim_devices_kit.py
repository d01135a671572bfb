"""Helpers for the simulated-device tests: a test plant and the backend matrix.

The contract suite runs unchanged against ``sim://`` and ``sim+serial://``; with the
environment variable ``CONTINUUM_WRENCH_HARDWARE_URL`` set (and ``-m hardware``) it runs
against a real rig too (motion tests move the actuators by at most 0.1 mm).
"""

from __future__ import annotations

import asyncio
import os
import sys
import threading
from collections.abc import Coroutine
from typing import Any

import numpy as np
import pytest

from continuum_wrench.sim_backend.devices.model import DeviceConfig

PRELOAD_N = np.array([0.5, 1.0, 1.5, -0.5, -1.0, 2.0, 0.0, 0.25, -0.25])
STIFFNESS_N_PER_M = 2000.0


class SpringPlant:
    """Test plant: each backbone a linear spring with a preload, plus an optional load."""

    def __init__(self, n_segments: int = 3, scenario: Any = None) -> None:
        n = 3 * n_segments
        self.preload_n = np.resize(PRELOAD_N, n)
        # A scenario can hang a "weight": [spring] extra_n = [...] from t = at_s.
        spring = dict((scenario or {}).get("spring", {}))
        self.load_n = np.resize(np.asarray(spring.get("extra_n", [0.0]), dtype=float), n)
        self.at_ns = int(float(spring.get("at_s", 0.0)) * 1e9)
        self.t0_ns: int | None = None
        self.extra_n = np.zeros(n)
        self.last_x = np.zeros(n)

    def forces_n(self, t_ns: int, actuator_positions_m: np.ndarray) -> np.ndarray:
        self.last_x = actuator_positions_m
        if self.t0_ns is None:
            self.t0_ns = t_ns
        self.extra_n = self.load_n if t_ns - self.t0_ns >= self.at_ns else 0.0 * self.load_n
        return self.preload_n + self.extra_n + STIFFNESS_N_PER_M * actuator_positions_m

    def truth(self) -> dict[str, Any]:
        return {"preload_n": self.preload_n.copy(), "extra_n": self.extra_n.copy()}


#: An ideal board: no gain/offset errors, no drift (noise stays on).
IDEAL = DeviceConfig(gain_error_std=0.0, offset_error_std_counts=0.0, drift_std_counts_per_s=0.0)

SIM_URLS = ["sim://", "sim+serial://"]


def backend_params() -> list[Any]:
    params: list[Any] = list(SIM_URLS)
    hw = os.environ.get("CONTINUUM_WRENCH_HARDWARE_URL")
    params.append(
        pytest.param(
            hw or "hardware",
            marks=[
                pytest.mark.hardware,
                pytest.mark.skipif(not hw, reason="set CONTINUUM_WRENCH_HARDWARE_URL"),
            ],
        )
    )
    return params


def sim_options(url: str, **kw: Any) -> dict[str, Any]:
    """Keyword options for open_backend: sim schemes get the spring plant."""
    if url.startswith("sim"):
        kw.setdefault("plant_factory", SpringPlant)
        kw.setdefault("device_config", IDEAL)
    return kw


def run(coro: Coroutine[Any, Any, Any], timeout_s: float = 60.0) -> Any:
    """Run a coroutine with a hang guard (a guard, not a timing assertion)."""

    async def guarded() -> Any:
        loop = asyncio.get_running_loop()
        done = threading.Event()

        def dump() -> None:  # diagnostics if the guard itself cannot fire
            if not done.wait(timeout_s / 2):
                for task in asyncio.all_tasks(loop):
                    task.print_stack(file=sys.stderr)

        threading.Thread(target=dump, daemon=True).start()
        try:
            return await asyncio.wait_for(coro, timeout_s)
        finally:
            done.set()

    return asyncio.run(guarded())
