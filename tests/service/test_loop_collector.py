"""The cyclic collector during a run: off inside cycles, run by the loop in its idle time,
restored afterwards; the run is whole (every sample, no gap)."""

from __future__ import annotations

import asyncio
import contextlib
import gc

from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.errors import SafetyError

LIGHT = {"device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002}}


def test_the_loop_collects_in_its_idle_time_and_restores_the_collector():
    seen: dict[str, object] = {}
    passes: list[int] = []

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            passes.append(info["generation"])

    def on_start(service) -> None:
        async def watch() -> None:
            for _ in range(500):  # the loop starts after this hook returns
                await asyncio.sleep(0.01)
                with contextlib.suppress(SafetyError):
                    await service.after_samples(20)
                    break
            seen["enabled_during"] = gc.isenabled()
            counts = []
            for _ in range(10):
                # garbage in cycles, the way a long run makes it
                for _ in range(5000):
                    a: list = []
                    a.append(a)
                await service.after_samples(20)
                counts.append(gc.get_count()[0])
            seen["counts"] = counts

        asyncio.get_running_loop().create_task(watch())

    was = gc.isenabled()
    gc.callbacks.append(on_gc)
    try:
        s = asyncio.run(
            run_service(
                RunOptions(
                    duration_s=2.0, scenario=LIGHT, status=False, signals=False, on_start=on_start
                )
            )
        )
    finally:
        gc.callbacks.remove(on_gc)
    assert gc.isenabled() == was
    assert seen["enabled_during"] is False
    assert passes, "the loop never collected"
    threshold = gc.get_threshold()[0]
    # collected as it went: the youngest generation never grew far past the threshold
    assert max(seen["counts"]) < 20 * threshold + 5000
    assert s["gaps"] == 0 and s["samples"] > 0
