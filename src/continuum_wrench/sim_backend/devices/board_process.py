"""The simulated board in a child process: its own interpreter, its own GIL, its own core.

``sim://`` and ``sim+serial://`` run the device emulator here by default, as a real rig's
board runs on its own processor: the board's 1 kHz tick (plant, 12-bit load cells, frame
encoding) then never competes with the acquisition loop for the interpreter lock. The host
side is unchanged and talks to it over a real transport that crosses processes:

- CAN: one end of the host's ``AF_UNIX`` socket pair, passed to the child as a descriptor
  (python-can interface ``socketpair``, ``actuation.socketpair_bus``): no address, no path,
  reachable by the host and the board only;
- serial: the pseudo-terminal the board opens (its slave path comes back at start-up).

What a real rig cannot offer travels beside the wire: the plant's truth through a small
shared-memory block the board rewrites after every tick (a sequence lock, no round trip per
read), and run-time commands (``set_loads``, fault injection) through a pipe with an
acknowledgement, so a bad load table raises in the caller.

Boards are children of ``continuum_wrench.host.children`` (a fork server of our own, not
``multiprocessing``: see there why). A board exits when its host goes away (its control
socket closes), the server when the host process does.
"""

from __future__ import annotations

import contextlib
import math
import mmap
import os
import signal
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from continuum_wrench.actuation.socketpair_bus import INTERFACE as SOCKETPAIR
from continuum_wrench.errors import (
    BackendStateError,
    BackendUnavailableError,
    ContinuumWrenchError,
    DisconnectedError,
)
from continuum_wrench.host.children import fork_child
from continuum_wrench.sim_backend.devices.emulator import prepared_loads
from continuum_wrench.sim_backend.scenario import build_model

__all__ = [
    "TRUTH_KEYS",
    "BoardProcess",
    "TruthWriter",
    "truth_layout",
    "truth_size",
    "truth_slot_size",
]

#: the truth entries carried through shared memory: (key, shape for n segments)
TRUTH_KEYS: tuple[tuple[str, Any], ...] = (
    ("wrench", lambda n: (6,)),
    ("psi", lambda n: (2 * n,)),
    ("tau_true_n", lambda n: (3 * n,)),
    ("tau_measured_n", lambda n: (3 * n,)),
    ("tip_rotation", lambda n: (3, 3)),
    ("tip_position_m", lambda n: (3,)),
)
#: the board's entry point in a child of ``continuum_wrench.host.children``
BOARD_ENTRY = f"{__name__}:_board_child"
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
CALL_TIMEOUT_S = 5.0
#: reads of both truth slots before the last truth this host read is returned instead
TRUTH_READ_TRIES = 1000


def truth_layout(n_segments: int) -> list[tuple[str, tuple[int, ...], int, int]]:
    """Where each truth key sits in one slot: [0] sequence lock, [1] generation (0: unwritten)."""
    out, offset = [], 2
    for key, shape_of in TRUTH_KEYS:
        shape = shape_of(n_segments)
        size = math.prod(shape)
        out.append((key, shape, offset, offset + size))
        offset += size
    return out


def truth_slot_size(n_segments: int) -> int:
    return truth_layout(n_segments)[-1][3]


def truth_size(n_segments: int) -> int:
    """Two slots: the board writes them in turn, so one is always whole and at most a tick old."""
    return 2 * truth_slot_size(n_segments)


# ---------------------------------------------------------------------- the child side
class TruthWriter:
    """Copies the plant's truth into shared memory after every tick.

    Two slots, written in turn, each under its own sequence lock and stamped with a
    generation: a reader that finds the board preempted mid-write in one slot takes the
    other, which is the tick before. A plant that counts the changes of its truth
    (``truth_version``) is copied only when it changed: at rest, or between the re-solves
    of a move, the newest slot already holds it.
    """

    def __init__(self, buf: np.ndarray, plant: Any, n_segments: int) -> None:
        self.buf = buf
        self.plant = plant
        self.get = getattr(plant, "truth", None)
        self.layout = truth_layout(n_segments)
        self.slot = truth_slot_size(n_segments)
        self.generation = 0
        self.written: int | None = None  # the plant's truth_version last copied

    def __call__(self, _t_ns: int) -> None:
        if not callable(self.get):
            return
        version = getattr(self.plant, "truth_version", None)
        if version is not None and version == self.written:
            return
        self.written = version  # read before the truth: a change meanwhile is copied next
        truth = self.get()
        self.generation += 1
        base = (self.generation % 2) * self.slot
        b = self.buf[base : base + self.slot]
        b[0] += 1.0  # odd: writing
        for key, _shape, lo, hi in self.layout:
            value = truth.get(key)
            if value is not None:
                b[lo:hi] = np.ravel(value)
        b[1] = float(self.generation)
        b[0] += 1.0  # even: consistent


def _board_child(conn: Connection, fds: list[int], spec: Mapping[str, Any]) -> None:
    """Board entry point (``host.children``): build it, report ready, serve until stopped."""
    _serve(conn, fds[0], fds[1] if len(fds) > 1 else -1, spec)


def _serve(conn: Connection, truth_fd: int, bus_fd: int, spec: Mapping[str, Any]) -> None:
    n = int(spec["n_segments"])
    shm = mmap.mmap(truth_fd, truth_size(n) * 8)
    os.close(truth_fd)
    emulator: Any = None
    try:
        try:
            model = build_model(n, **spec["sim_options"])
            buf = np.ndarray((truth_size(n),), dtype=np.float64, buffer=shm)
            options = dict(spec["emulator_options"])
            options.setdefault("on_tick", TruthWriter(buf, model.plant, n))
            if spec["kind"] == "can":
                from continuum_wrench.sim_backend.devices.can_device import CanDeviceEmulator

                # the board's end of the host's socket pair is its bus (socketpair_bus)
                emulator = CanDeviceEmulator(
                    model,
                    str(bus_fd),
                    fd=spec["fd"],
                    interface=SOCKETPAIR,
                    bus_kwargs={"fd": spec["fd"]},
                    **options,
                )
                bus_fd = -1  # the bus owns it
                info: dict[str, Any] = {}
            else:
                from continuum_wrench.sim_backend.devices.serial_device import (
                    SerialDeviceEmulator,
                )

                emulator = SerialDeviceEmulator(model, baud=spec["baud"], **options)
                info = {"path": emulator.path}
            emulator.start()
        except ContinuumWrenchError as exc:
            conn.send(("error", exc))
            return
        except Exception as exc:  # anything else: report it typed, by name
            conn.send(("error", BackendUnavailableError(f"simulated board: {exc!r}")))
            return
        conn.send(("ready", info))
        while True:
            try:
                if not conn.poll(0.2):
                    if emulator.error is not None:
                        return  # the board thread died: the host sees a silent board
                    continue
                cmd, args = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone
            if cmd == "stop":
                emulator.stop()
                emulator = None
                with contextlib.suppress(OSError):
                    conn.send(("ok", None))
                return
            try:
                if cmd == "set_loads":
                    emulator.at_host_tick(args[1], prepared_loads(model.plant, args[0]))
                    result: Any = None
                elif cmd in ("inject", "disconnect", "drop_samples"):
                    result = getattr(emulator, cmd)(*args)
                elif cmd == "stats":
                    result = dict(vars(emulator.stats))
                else:
                    raise BackendStateError(f"simulated board: unknown command {cmd!r}")
            except ContinuumWrenchError as exc:
                conn.send(("error", exc))
            except Exception as exc:
                conn.send(("error", BackendStateError(f"simulated board: {exc!r}")))
            else:
                conn.send(("ok", result))
    finally:
        if emulator is not None:
            with contextlib.suppress(Exception):
                emulator.stop()
        if bus_fd >= 0:
            with contextlib.suppress(OSError):
                os.close(bus_fd)
        conn.close()


# ---------------------------------------------------------------------- the host side
class BoardProcess:
    """Start, talk to and stop a simulated board in a child process (see module doc)."""

    def __init__(
        self,
        kind: str,
        n_segments: int,
        sim_options: Mapping[str, Any],
        emulator_options: Mapping[str, Any] | None = None,
        *,
        bus_fd: int = -1,
        fd: bool = False,
        baud: int | None = None,
    ) -> None:
        if kind not in ("can", "serial"):
            raise BackendStateError(f"unknown board transport {kind!r}")
        self.kind = kind
        self.n_segments = n_segments
        self._spec = {
            "kind": kind,
            "n_segments": n_segments,
            "sim_options": dict(sim_options),
            "emulator_options": dict(emulator_options or {}),
            "fd": fd,
            "baud": baud,
        }
        if kind == "can" and bus_fd < 0:
            raise BackendStateError("a CAN board needs its end of the bus (bus_fd)")
        self._bus_fd = bus_fd
        self._layout = truth_layout(n_segments)
        self._slot = truth_slot_size(n_segments)
        self._pid: int | None = None
        self._conn: Connection | None = None
        self._mm: mmap.mmap | None = None
        self._buf: np.ndarray | None = None
        self._lock = threading.Lock()
        #: (generation, mapping) of the newest truth read: one attribute, so that two
        #: threads reading at once never pair one read's mapping with the other's generation
        self._last: tuple[float, dict[str, Any]] | None = None
        self.info: dict[str, Any] = {}

    # -------------------------------------------------------------- lifecycle
    def start(self) -> dict[str, Any]:
        """Start the board and wait until it runs; returns what it reported."""
        size = truth_size(self.n_segments) * 8
        memfd = os.memfd_create("continuum-wrench-truth")
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            os.ftruncate(memfd, size)
            self._mm = mmap.mmap(memfd, size)
            self._buf = np.ndarray((size // 8,), dtype=np.float64, buffer=self._mm)
            self._last = None  # a new board, a new count
            fds = [theirs.fileno(), memfd] + ([self._bus_fd] if self._bus_fd >= 0 else [])
            self._pid = fork_child(BOARD_ENTRY, self._spec, fds)
        except (OSError, BackendUnavailableError) as exc:
            mine.close()
            self._release()
            raise BackendUnavailableError(
                f"cannot start the simulated board process ({exc}); use process=0 to run "
                "it in this process"
            ) from exc
        finally:
            theirs.close()
            os.close(memfd)
        conn = Connection(mine.detach())
        self._conn = conn
        try:
            ready = conn.poll(START_TIMEOUT_S)
            status, payload = conn.recv() if ready else ("timeout", None)
        except (EOFError, OSError) as exc:
            self.stop()
            raise BackendUnavailableError(
                "the simulated board process died while starting; run with process=0 "
                "to see its error in this process"
            ) from exc
        if status == "timeout":
            self.stop()
            raise BackendUnavailableError(
                f"the simulated board process did not start within {START_TIMEOUT_S:.0f} s"
            )
        if status != "ready":
            self.stop()
            raise payload
        self.info = dict(payload)
        return self.info

    def stop(self) -> None:
        """Stop the board (idempotent): a polite request, then SIGTERM, then SIGKILL."""
        with self._lock:
            conn, pid = self._conn, self._pid
            self._conn = self._pid = None
        answered = gone = False
        if conn is not None:
            try:
                conn.send(("stop", ()))
                if conn.poll(STOP_TIMEOUT_S):
                    conn.recv()
                    answered = True
            except (EOFError, OSError):
                gone = True  # the board has exited: its pid may already be someone else's
            conn.close()
        else:
            gone = True
        if pid is not None and not answered and not gone:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    break
                time.sleep(0.1)
        self._release()

    def _release(self) -> None:
        self._buf = None
        if self._mm is not None:
            with contextlib.suppress(Exception):
                self._mm.close()
            self._mm = None

    @property
    def alive(self) -> bool:
        return self._conn is not None

    @property
    def pid(self) -> int | None:
        """Process id of the board (None when stopped)."""
        return self._pid

    # -------------------------------------------------------------- beside the wire
    def truth(self) -> dict[str, Any] | None:
        """The latest truth the board published (at most one tick old), None before its first.

        While the board has published nothing newer (at rest, or between a move's re-solves)
        this is the same mapping as the last call's; its arrays are read-only."""
        buf = self._buf
        if buf is None:
            return None
        n = self._slot
        last = self._last
        l0, l1 = buf[0], buf[n]
        if (
            last is not None
            and not (l0 % 2.0 or l1 % 2.0)  # neither slot being written
            and max(buf[1], buf[n + 1]) == last[0]
            and buf[0] == l0
            and buf[n] == l1
        ):
            return last[1]
        best: np.ndarray | None = None
        started = False
        for attempt in range(TRUTH_READ_TRIES):
            for base in (0, n):
                s1 = buf[base]
                started = started or s1 != 0.0
                if s1 % 2.0:
                    continue  # the board is writing this slot: the other one is whole
                data = buf[base : base + n].copy()
                if buf[base] == s1 and data[1] > 0.0 and (best is None or data[1] > best[1]):
                    best = data
            if best is not None or not started:
                break
            # lapped by the board in both slots (this reader was preempted): read again
            if attempt:
                time.sleep(0)
        if best is None:
            return None if last is None else last[1]
        best.setflags(write=False)  # shared by the calls until the next generation
        out: dict[str, Any] = {}
        for key, shape, lo, hi in self._layout:
            out[key] = best[lo:hi].reshape(shape)
        generation = float(best[1])
        last = self._last
        if last is None or generation >= last[0]:  # a slower reader keeps the newer one
            self._last = (generation, out)
        return out

    def call(self, cmd: str, *args: Any) -> Any:
        """Run a command in the child and return its result (its typed error is raised)."""
        with self._lock:
            conn = self._conn
            if conn is None:
                raise DisconnectedError("the simulated board process is not running")
            try:
                conn.send((cmd, args))
                if not conn.poll(CALL_TIMEOUT_S):
                    # a late answer would be taken for the next call's: the link is broken
                    self._conn = None
                    conn.close()
                    raise DisconnectedError(
                        f"the simulated board did not answer {cmd!r} in {CALL_TIMEOUT_S:.0f} s"
                    )
                status, payload = conn.recv()
            except (EOFError, OSError) as exc:
                raise DisconnectedError(f"the simulated board process is gone ({exc})") from exc
        if status == "error":
            raise payload
        return payload

    def set_loads(
        self, tables: Sequence[Mapping[str, Any]], at_host_tick: int | None = None
    ) -> None:
        """Replace the plant's loads (checked now), at the host's tick ``at_host_tick`` on a
        lockstep clock (``DeviceEmulator.at_host_tick``), else now."""
        self.call("set_loads", [dict(t) for t in tables], at_host_tick)
