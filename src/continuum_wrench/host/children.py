"""Child processes forked by a small fork server of our own (one per host process).

Used for the parts that must not share the host's interpreter lock with the acquisition
loop: the simulated board (``sim_backend.devices.board_process``) and the live view
(``logging.process_sink``). The server is started with ``python -m`` on first use; it is
single-threaded, so forking it is safe, and it preloads the heavy modules once
(:data:`PRELOAD`). multiprocessing's ``spawn`` and ``forkserver`` methods are not used:
they re-import the user's main script in every child (a script without a ``__main__``
guard would run again), and a plain ``fork`` of the multi-threaded host is unsafe.

A request names the child's entry point (``"module:function"``), a picklable spec and up to
four file descriptors; the child runs ``function(Connection(fds[0]), fds[1:], spec)`` and
exits when it returns. Children are reaped by the kernel; the server exits when its host
does (its socket closes).
"""

from __future__ import annotations

import importlib
import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
import traceback
from collections.abc import Callable, Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

from continuum_wrench.errors import BackendUnavailableError

__all__ = ["MAX_FDS", "MAX_REQUEST_BYTES", "PRELOAD", "fork_child", "on_new_server", "server_pid"]

#: modules the server imports before it forks anything (names, not imports: the server is
#: infrastructure below every layer; a child imports what it needs either way)
PRELOAD = (
    "numpy",
    "continuum_wrench.sim_backend.devices.backends",
    "continuum_wrench.sim_backend.devices.can_device",
    "continuum_wrench.sim_backend.devices.serial_device",
    "continuum_wrench.sim_backend.plant",
)
#: the largest request the server takes (a pickled scenario; seqpacket keeps bounds)
MAX_REQUEST_BYTES = 1 << 20
MAX_FDS = 4


class _ForkServer:
    def __init__(self) -> None:
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        env = dict(os.environ)
        src = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))  # .../src
        env["PYTHONPATH"] = os.pathsep.join([src, *sys.path])
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", __name__, "--serve", str(theirs.fileno())],
                pass_fds=[theirs.fileno()],
                stdin=subprocess.DEVNULL,
                env=env,
            )
        finally:
            theirs.close()
        self.sock = mine
        self.lock = threading.Lock()
        self.broken = False

    def fork(self, entry: str, spec: Mapping[str, Any], fds: Sequence[int]) -> int:
        data = pickle.dumps((entry, dict(spec)))
        if len(data) > MAX_REQUEST_BYTES:
            raise BackendUnavailableError(
                f"the options of {entry} are too large for a child ({len(data)} bytes pickled)"
            )
        if not 1 <= len(fds) <= MAX_FDS:
            raise BackendUnavailableError(f"a child takes 1 to {MAX_FDS} file descriptors")
        with self.lock:
            try:
                socket.send_fds(self.sock, [data], list(fds))
                reply = self.sock.recv(64)
            except OSError as exc:
                self.broken = True
                raise BackendUnavailableError(
                    f"the child-process fork server failed: {exc}"
                ) from exc
            except BaseException:
                self.broken = True  # interrupted mid-request: its reply would go to the next
                raise
        if not reply:
            self.broken = True
            raise BackendUnavailableError("the child-process fork server exited")
        return int(reply.decode())

    @property
    def alive(self) -> bool:
        return not self.broken and self.proc.poll() is None


_server_lock = threading.Lock()
_server: _ForkServer | None = None
_new_server_hooks: list[Callable[[int], None]] = []


def on_new_server(hook: Callable[[int], None]) -> None:
    """Call ``hook(pid)`` each time a fork server starts (``host.cpu`` places it)."""
    _new_server_hooks.append(hook)


def server_pid() -> int | None:
    """Process id of the fork server (its children are the boards and views), or None."""
    return None if _server is None else _server.proc.pid


def fork_child(entry: str, spec: Mapping[str, Any], fds: Sequence[int]) -> int:
    """Fork a child that runs ``entry(Connection(fds[0]), fds[1:], spec)``; its pid.

    The caller keeps its own copies of ``fds`` (close them after this returns).
    """
    global _server
    with _server_lock:
        if _server is None or not _server.alive:
            _server = _ForkServer()
            for hook in _new_server_hooks:
                hook(_server.proc.pid)
        server = _server
    return server.fork(entry, spec, fds)


def _run_child(entry: str, conn_fd: int, fds: list[int], spec: dict[str, Any]) -> None:
    mod_name, _, fn_name = entry.partition(":")
    fn = getattr(importlib.import_module(mod_name), fn_name)
    fn(Connection(conn_fd), fds, spec)


def _serve(fd: int) -> None:
    """The server's loop (a single-threaded process: forking it is safe)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the host decides when children stop
    for name in PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:  # a child that needs it reports the error itself
            pass
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # children are reaped by the kernel
    sock = socket.socket(fileno=fd)
    while True:
        try:
            data, fds, _flags, _addr = socket.recv_fds(sock, MAX_REQUEST_BYTES, MAX_FDS)
        except OSError:
            return
        if not data:
            return  # the host is gone
        pid = os.fork()
        if pid == 0:  # the child
            code = 0
            try:
                sock.close()
                signal.signal(signal.SIGCHLD, signal.SIG_DFL)  # SIGINT stays ignored: a
                # Ctrl-C reaches the whole process group, and the host stops its children
                entry, spec = pickle.loads(data)
                _run_child(entry, fds[0], list(fds[1:]), spec)
            except BaseException:
                traceback.print_exc()  # the host sees a closed connection; say why here
                code = 1
            finally:
                os._exit(code)
        for f in fds:
            os.close(f)
        sock.send(str(pid).encode())


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--serve":
        _serve(int(sys.argv[2]))
    else:
        sys.exit("usage: python -m continuum_wrench.host.children --serve FD")
