"""Host machinery, used by the rig (``daq.rig``) and the CLI only: the loop thread's CPU
(:mod:`.cpu`), the fork server of child processes (:mod:`.children`) and the run's policy
(:mod:`.policy`: switch interval, frozen collector, CPU). The layers below take hooks
(``on_thread_start``) instead of importing this package; see docs/logging.md.

Submodules are imported lazily: ``python -m continuum_wrench.host.children`` (the fork
server) must not find its own module imported by the package first.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "CpuPlacement",
    "HostPolicy",
    "check_cpu",
    "fork_child",
    "leave_loop_cpu",
    "parse_cpu",
    "place_loop",
]

_WHERE = {
    "CpuPlacement": "cpu",
    "check_cpu": "cpu",
    "leave_loop_cpu": "cpu",
    "parse_cpu": "cpu",
    "place_loop": "cpu",
    "fork_child": "children",
    "HostPolicy": "policy",
}


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{where}"), name)
