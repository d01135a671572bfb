"""Bounded waits on a condition: the one way the tests wait for something to happen.

A test never sleeps "long enough" for another thread, process or task to get somewhere: it
polls the condition itself, at most ``timeout_s`` seconds, and fails with a message naming
what it waited for. The timeout is a bound against hanging, never a measurement, so it is
generous (a loaded 2-core machine); nothing asserts on how long the wait took.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

__all__ = ["async_wait_until", "wait_until"]


def wait_until(
    cond: Callable[[], object], what: str, *, timeout_s: float = 60.0, poll_s: float = 0.01
) -> None:
    """Return once ``cond()`` is true; fail after ``timeout_s`` s saying what was awaited."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)  # the poll interval of this bounded wait


async def async_wait_until(
    cond: Callable[[], object], what: str, *, timeout_s: float = 60.0, poll_s: float = 0.001
) -> None:
    """``wait_until`` for a coroutine: the event loop runs the others while it polls."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(poll_s)  # the poll interval of this bounded wait
