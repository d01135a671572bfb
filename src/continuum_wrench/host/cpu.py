"""CPU placement: the acquisition loop's thread gets a CPU of its own.

On a machine with two or more usable CPUs, the service pins the thread that runs the loop
to one CPU and moves the helper processes it started to the others. The helpers are the
simulated board and the live view: every child of the fork server (:mod:`.children`), and the
server itself, so that later children start there too. The loop then never waits behind
them for its CPU, and its caches stay warm between samples.

``auto`` takes the highest-numbered CPU the process may use: CPU 0 usually takes most of
the device interrupts. It does nothing with fewer than two CPUs, or where the platform has
no affinity calls (macOS, Windows), or when the kernel refuses (a restricted container);
an explicit CPU number that cannot be had is an error instead.

The process's other threads (the recorder's file writer, the view's pipe sender) are left
where the scheduler puts them. A sink thread started during the run calls its
``on_thread_start`` hook, which the rig sets to :func:`leave_loop_cpu`: it takes the loop
thread's old affinity; any other thread the loop's thread starts inherits its CPU.
:meth:`CpuPlacement.restore` gives every thread of this process, and the fork server with
its remaining children, the affinity it had before (one started during the run: the loop
thread's old one). The measured figures behind these choices are in docs/logging.md
("The loop's CPU and the collector").
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterable, Iterator

from continuum_wrench.errors import BadValueError
from continuum_wrench.host import children

__all__ = [
    "CpuPlacement",
    "check_cpu",
    "children_of",
    "helper_cpus",
    "leave_loop_cpu",
    "parse_cpu",
    "place_loop",
    "place_new_helper",
]

_active: CpuPlacement | None = None
_lock = threading.Lock()


def parse_cpu(text: str | int | None) -> str | int | None:
    """``auto``, ``none`` or a CPU number (the ``--cpu`` option); typed error otherwise."""
    if text is None or isinstance(text, int):
        if isinstance(text, int) and text < 0:
            raise BadValueError(f"loop CPU: {text} is negative (a CPU number, auto or none)")
        return text
    word = str(text).strip().lower()
    if word in ("auto", "none"):
        return None if word == "none" else "auto"
    try:
        cpu = int(word)
    except ValueError:
        raise BadValueError(f"loop CPU: {text!r} is not a CPU number, 'auto' or 'none'") from None
    return parse_cpu(cpu)


def _allowed() -> frozenset[int]:
    """The CPUs this process may use (while a run is pinned: all of them, not its one)."""
    p = _active
    if p is not None:
        return p.helpers | {p.loop_cpu}
    return frozenset(os.sched_getaffinity(0))


def check_cpu(cpu: str | int | None) -> str | int | None:
    """``parse_cpu``, and an explicit CPU must be one of two or more this process may use
    (checked before a run opens anything)."""
    cpu = parse_cpu(cpu)
    if not isinstance(cpu, int):
        return cpu
    if _active is not None:
        raise BadValueError(f"loop CPU {cpu}: another run in this process has pinned its loop")
    if not _affinity_calls():
        raise BadValueError(f"loop CPU {cpu}: this platform cannot pin threads")
    allowed = _allowed()
    if cpu not in allowed:
        raise BadValueError(f"loop CPU {cpu} is not one this process may use ({sorted(allowed)})")
    if len(allowed) < 2:
        raise BadValueError(f"loop CPU {cpu}: the process may use only that one CPU")
    return cpu


def _affinity_calls() -> bool:
    return hasattr(os, "sched_getaffinity") and hasattr(os, "sched_setaffinity")


def _threads(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def children_of(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (scanned from /proc)."""
    out: list[int] = []
    try:
        entries = os.listdir("/proc")
    except OSError:
        return out
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        # the command name is in parentheses and may hold spaces: parse after the last ')'
        fields = stat[stat.rfind(b")") + 2 :].split()
        if len(fields) > 1 and int(fields[1]) == pid:
            out.append(int(entry))
    return out


def _get(tid: int) -> frozenset[int] | None:
    try:
        return frozenset(os.sched_getaffinity(tid))
    except OSError:
        return None  # the thread is gone


def _set(tid: int, cpus: Iterable[int]) -> bool:
    try:
        os.sched_setaffinity(tid, set(cpus))
    except OSError:
        return False  # gone, or not ours to move
    return True


class CpuPlacement:
    """One run's placement: the loop thread on ``loop_cpu``, the helpers on the rest."""

    def __init__(self, loop_cpu: int, helpers: frozenset[int]) -> None:
        self.loop_cpu = loop_cpu
        self.helpers = helpers
        self._loop_tid = threading.get_native_id()
        self._saved: dict[int, frozenset[int]] = {}  # this process's threads
        self._saved_helpers: dict[int, frozenset[int]] = {}  # the server and its children
        self._loop_mask: frozenset[int] = frozenset()

    def apply(self) -> None:
        """Pin the calling (loop) thread and move the helper processes."""
        for tid in _threads(os.getpid()):
            mask = _get(tid)
            if mask is not None:
                self._saved[tid] = mask
        self._loop_mask = self._saved.get(self._loop_tid) or frozenset(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {self.loop_cpu})  # pid 0: the calling thread only
        self.move_helpers()

    def move_helpers(self) -> None:
        """Move the fork server and all its children (every thread) to the helper CPUs."""
        server = children.server_pid()
        if server is None:
            return
        for pid in [server, *children_of(server)]:
            for tid in _threads(pid):
                if tid not in self._saved_helpers:
                    mask = _get(tid)
                    if mask is None:
                        continue
                    self._saved_helpers[tid] = mask
                _set(tid, self.helpers)

    def restore(self) -> None:
        """Every thread back to the affinity it had before :meth:`apply` (one started or
        forked during the run: the loop thread's old affinity)."""
        for tid in _threads(os.getpid()):
            _set(tid, self._saved.get(tid, self._loop_mask))
        server = children.server_pid()
        if server is not None:
            for pid in [server, *children_of(server)]:
                for tid in _threads(pid):
                    _set(tid, self._saved_helpers.get(tid, self._loop_mask))


def leave_loop_cpu() -> None:
    """Called first thing by a helper thread (a sink's writer or sender): while a run has
    pinned its loop, give the calling thread the affinity the loop thread had before. One
    started from the loop's thread would otherwise be held on the loop's CPU, and preempt
    the loop there."""
    p = _active
    if p is not None and threading.get_native_id() != p._loop_tid:
        _set(0, p._loop_mask)


def helper_cpus() -> frozenset[int] | None:
    """The CPUs of the helpers while a placement is active, else None."""
    p = _active
    return None if p is None else p.helpers


def place_new_helper(pid: int) -> None:
    """A helper process started now (the fork server of :mod:`.children`): to the helper CPUs
    while a run is pinned; under the placement's lock, so a run that is ending puts it
    back (its restore scans the server) or never moves it."""
    with _lock:
        p = _active
        if p is not None:
            _set(pid, p.helpers)


@contextlib.contextmanager
def place_loop(cpu: str | int | None = "auto") -> Iterator[CpuPlacement | None]:
    """Pin the calling thread (the loop's) for the ``with`` block; yields the placement,
    or None when nothing is pinned (``cpu`` None, one CPU, another run in this process
    already pinned, or ``auto`` refused by the kernel)."""
    global _active
    cpu = check_cpu(cpu)
    if cpu is None or not _affinity_calls():
        yield None
        return
    allowed = _allowed()
    if isinstance(cpu, int):
        loop_cpu = cpu
    elif len(allowed) < 2:
        yield None
        return
    else:
        loop_cpu = max(allowed)
    placement = CpuPlacement(loop_cpu, allowed - {loop_cpu})
    refused: OSError | None = None
    with _lock:
        busy = _active is not None
        if not busy:
            try:
                placement.apply()
            except OSError as exc:
                placement.restore()
                refused = exc
            except BaseException:
                placement.restore()
                raise
            else:
                _active = placement
    if busy or refused is not None:
        if cpu != "auto":
            why = "another run in this process has pinned" if busy else f"refused: {refused}"
            raise BadValueError(f"loop CPU {cpu}: {why}")
        yield None
        return
    try:
        yield placement
    finally:
        with _lock:  # a fork server started meanwhile is placed under the same lock
            _active = None
            placement.restore()


children.on_new_server(place_new_helper)  # a pinned run: keep new children off its CPU
