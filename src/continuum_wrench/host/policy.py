"""The host's settings for one run: the thread switch interval, the cyclic collector and the
loop thread's CPU (:mod:`.cpu`), each restored when the run ends.

The collector: what the set-up built lives for the whole run, so it is collected and frozen
(``gc.freeze``) before the link opens, and frozen again without a collection just before
the loop starts; otherwise the collector's first full pass walks all of it mid-run (10-30 ms
with the loop stalled on the 2-core VM; docs/logging.md).
"""

from __future__ import annotations

import contextlib
import gc
import sys

from continuum_wrench.host.cpu import CpuPlacement, place_loop

__all__ = ["HostPolicy"]


class HostPolicy:
    """The host's settings for a run: the thread switch interval, the cyclic collector,
    the loop thread's CPU. Entered by ``Rig.host_policy``; restored on exit."""

    def __init__(self, switch_interval_s: float, loop_cpu: str | int | None) -> None:
        self.switch_interval_s = switch_interval_s
        self.loop_cpu = loop_cpu
        self.placement: CpuPlacement | None = None
        self._stack = contextlib.ExitStack()

    def freeze(self, collect: bool = True) -> None:
        """What was built so far lives for the whole run: out of the collector's full
        passes (the first such pass, 10-30 ms on the 2-core VM, had stalled the loop
        mid-run). ``collect=False`` once the board is sending (no pause then)."""
        if collect:
            gc.collect()
        gc.freeze()

    def place_loop(self) -> int | None:
        """Put this (the loop's) thread on its CPU; returns the CPU or None."""
        self.placement = self._stack.enter_context(place_loop(self.loop_cpu))
        return None if self.placement is None else self.placement.loop_cpu

    def __enter__(self) -> HostPolicy:
        old = sys.getswitchinterval()
        sys.setswitchinterval(self.switch_interval_s)
        self._stack.callback(sys.setswitchinterval, old)
        self._stack.callback(gc.unfreeze)
        self.freeze()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()  # every thread and helper back where it was
