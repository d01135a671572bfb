"""A sink that runs another sink in a child process, fed with decimated records.

The Rerun SDK holds the interpreter lock while it builds and sends its columns (measured:
about 12 ms per quarter-second batch, up to 40 ms), which delays the acquisition loop of
the same process by as much. ``ChildProcessSink`` runs the inner sink (built in the child
from ``factory`` and ``kwargs``) in a child of ``continuum_wrench.host.children``, with its own
interpreter. Records are thinned before they cross: only ``topics``, and per topic at most
one record per ``min_period_s`` (what a display at tens of Hz needs), batched every
``batch_s``. ``publish`` never blocks: a batch is pickled in the caller and handed to a
sender thread, whose only work is the pipe write (the interpreter lock is released while
it writes); while the child is behind, at most ``max_batches`` wait and later ones are
dropped and counted (``dropped``). So it can run in the acquisition loop's own time
(:class:`~continuum_wrench.logging.IdleTimeSink`) as well as behind a ``QueuedSink``.

Errors: a record the inner sink refuses comes back as a ``BadRecordError`` on a later
``publish``; a child that dies or stops answering raises ``ChildSinkError`` (the queue
wrapper counts them; the loop never sees them).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler
from typing import Any

from continuum_wrench.errors import BadRecordError, ChildSinkError, InputError
from continuum_wrench.host.children import fork_child

__all__ = ["ChildProcessSink"]

ENTRY = f"{__name__}:_child_main"
START_TIMEOUT_S = 60.0  # the child imports the viewer SDK and warms it up
CLOSE_TIMEOUT_S = 30.0  # the child flushes the .rrd file


class ChildProcessSink:
    """Runs ``factory(**kwargs)`` in a child process (see the module docstring)."""

    def __init__(
        self,
        factory: str,
        kwargs: Mapping[str, Any] | None = None,
        *,
        topics: Iterable[str] | None = None,
        min_period_s: Mapping[str, float] | None = None,
        batch_s: float = 0.02,
        max_batches: int = 512,
        nice: int = 0,
        on_thread_start: Callable[[], None] | None = None,
    ) -> None:
        if ":" not in factory:
            raise InputError(f"factory must be 'module:callable', got {factory!r}")
        if not batch_s > 0:
            raise InputError(f"batch_s must be > 0, got {batch_s}")
        if not 0 <= nice <= 19:
            raise InputError(f"nice must be in [0, 19], got {nice}")
        self.factory = factory
        self.topics = None if topics is None else frozenset(topics)
        self._min_ns = {t: int(p * 1e9) for t, p in (min_period_s or {}).items()}
        self._last: dict[str, int] = {}
        self._thinned_before = False  # thinning() hands the thinning to a queue
        self._batch: list[tuple[str, int, Mapping[str, Any]]] = []
        self._batch_ns = int(batch_s * 1e9)
        self._batch_t0: int | None = None
        self._lock = threading.Lock()
        self._closed = False
        self.sent = 0
        self.thinned = 0
        self.dropped = 0
        self._max_batches = max(1, int(max_batches))
        self._outbox: deque[tuple[bytes, int]] = deque()
        self._wake = threading.Event()
        self._send_error: BaseException | None = None
        self._draining = False  # close() has handed over its last batch
        self._sender: threading.Thread | None = None
        self._on_thread_start = on_thread_start
        self.child_stats: dict[str, Any] = {}
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self.pid: int | None = fork_child(
                ENTRY,
                {"factory": factory, "kwargs": dict(kwargs or {}), "nice": int(nice)},
                [theirs.fileno()],
            )
        except BaseException:
            mine.close()
            raise
        finally:
            theirs.close()
        self._conn: Connection | None = Connection(mine.detach())
        self.info: dict[str, Any] = self._wait_ready()
        self._sender = threading.Thread(target=self._send_loop, name="sink-child-send", daemon=True)
        self._sender.start()

    def _send_loop(self) -> None:
        """The sender thread: write the pickled batches, in order, until closed."""
        if self._on_thread_start is not None:
            self._on_thread_start()
        outbox = self._outbox
        while True:
            while outbox:
                try:
                    data, n = outbox[0]
                except IndexError:  # emptied by the caller (the child is gone)
                    break
                conn = self._conn
                if conn is None or self._send_error is not None:
                    return
                try:
                    conn.send_bytes(data)
                except (EOFError, OSError) as exc:
                    self._send_error = exc
                    return
                with contextlib.suppress(IndexError):
                    outbox.popleft()
                self.sent += n
            if self._draining and not outbox:
                return
            self._wake.wait(0.5)
            self._wake.clear()

    def _wait_ready(self) -> dict[str, Any]:
        conn = self._conn
        assert conn is not None
        try:
            if not conn.poll(START_TIMEOUT_S):
                raise ChildSinkError(
                    f"{self.factory} did not start in a child within {START_TIMEOUT_S:.0f} s"
                )
            status, payload = conn.recv()
        except (EOFError, OSError) as exc:
            self.pid = None  # exited (EOF): do not signal a pid that may be reused
            conn.close()
            self._conn = None
            raise ChildSinkError(f"the child running {self.factory} died at start") from exc
        except ChildSinkError:
            self._kill()
            raise
        if status != "ready":
            self.pid = None  # it reported and returned: it exits by itself
            conn.close()
            self._conn = None
            raise payload  # the child's typed error (e.g. the viewer SDK is missing)
        return dict(payload)

    # -- Sink -------------------------------------------------------------------------------
    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """Thin, batch and (every ``batch_s`` of log time) send to the child."""
        if self.topics is not None and topic not in self.topics:
            return
        # due, whether or not this record passes the thinning; flushed after it is batched,
        # so that a failing flush counts it with its batch instead of losing it
        due = self._batch_t0 is not None and stamp_ns - self._batch_t0 >= self._batch_ns
        if self._thinned_before or self._passes(topic, stamp_ns):
            self._batch.append((topic, stamp_ns, record))
            if self._batch_t0 is None:
                self._batch_t0 = stamp_ns
        if due:
            self._flush()

    def _passes(self, topic: str, stamp_ns: int) -> bool:
        """The thinning: at most one record per ``min_period_s`` of log time per topic."""
        period = self._min_ns.get(topic)
        if not period:
            return True
        last = self._last.get(topic)
        if last is not None and stamp_ns - last < period:
            self.thinned += 1
            return False
        self._last[topic] = stamp_ns
        return True

    def thinning(self) -> Callable[[str, int], bool]:
        """The thinning as a ``(topic, stamp_ns) -> bool`` for a queue in front of this sink
        (``IdleTimeSink(admit=...)``): the records it drops are then never queued (at 1 kHz
        a display keeps about 3 % of them); :meth:`publish` no longer thins."""
        self._thinned_before = True
        return self._passes

    def _flush(self) -> None:
        batch, self._batch, self._batch_t0 = self._batch, [], None
        if not batch:
            return
        conn = self._conn
        if conn is None:
            self.dropped += len(batch)  # accepted by publish(): counted, not lost silently
            raise ChildSinkError(f"the child running {self.factory} is closed")
        errors: list[str] = []
        try:
            if self._send_error is not None:
                raise self._send_error
            while conn.poll(0):  # what the child reported since the last batch
                status, payload = conn.recv()
                if status == "errors":
                    errors += payload
        except (EOFError, OSError) as exc:
            self.dropped += len(batch) + sum(n for _, n in self._outbox)
            self._outbox.clear()
            self._gone()
            raise ChildSinkError(f"the child running {self.factory} is gone ({exc})") from exc
        if len(self._outbox) >= self._max_batches:
            self.dropped += len(batch)  # the child is behind: counted, never waited for
        else:
            self._outbox.append((bytes(ForkingPickler.dumps(("batch", batch))), len(batch)))
            self._wake.set()
        if errors:
            raise BadRecordError(f"{self.factory} refused {len(errors)} record(s): {errors[0]}")

    def close(self) -> None:
        """Send what is batched, let the child close its sink, and wait for it."""
        if self._closed:
            return
        self._closed = True
        conn = self._conn
        try:
            with contextlib.suppress(ChildSinkError, BadRecordError):
                self._flush()
            self._draining = True
            self._wake.set()
            if self._sender is not None:  # the batches already handed over go first
                self._sender.join(CLOSE_TIMEOUT_S)
                if self._sender.is_alive():
                    self._kill()
                    raise ChildSinkError(
                        f"the child running {self.factory} took no batch for "
                        f"{CLOSE_TIMEOUT_S:.0f} s"
                    )
            if conn is not None and self._send_error is None:
                conn.send(("close", None))
                deadline = time.monotonic() + CLOSE_TIMEOUT_S
                while conn.poll(max(0.0, deadline - time.monotonic())):
                    status, payload = conn.recv()
                    if status == "closed":
                        self.child_stats = dict(payload)
                        break
                else:
                    self._kill()  # alive but stuck in its close: do not leave it behind
                    raise ChildSinkError(
                        f"the child running {self.factory} did not close within "
                        f"{CLOSE_TIMEOUT_S:.0f} s"
                    )
        except (EOFError, OSError) as exc:
            raise ChildSinkError(f"the child running {self.factory} died at close") from exc
        finally:
            # batches never handed over (the child was gone or stuck) are counted
            self.dropped += sum(n for _, n in self._outbox) + len(self._batch)
            self._outbox.clear()
            self._batch = []
            self._conn = None
            if conn is not None:
                conn.close()
            self.pid = None

    def stats(self) -> dict[str, Any]:
        return {
            **self.child_stats,
            "sent": self.sent,
            "thinned": self.thinned,
            "dropped": self.dropped,
        }

    def _gone(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()
        self.pid = None  # it has exited (EOF): its pid may already be someone else's

    def _kill(self) -> None:
        pid, self.pid = self.pid, None
        if pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def _child_main(conn: Connection, _fds: list[int], spec: Mapping[str, Any]) -> None:
    """In the child: build the sink, say ready, publish batches until told to close."""
    from continuum_wrench.errors import ContinuumWrenchError

    if spec.get("nice"):  # best effort: it yields its CPU to the board and the host's threads
        with contextlib.suppress(OSError):
            os.nice(int(spec["nice"]))
    try:
        mod_name, _, attr = str(spec["factory"]).partition(":")
        sink = getattr(importlib.import_module(mod_name), attr)(**spec["kwargs"])
    except ContinuumWrenchError as exc:
        conn.send(("error", exc))
        return
    except Exception as exc:
        conn.send(("error", ChildSinkError(f"{spec['factory']}: {exc!r}")))
        return
    info = {k: getattr(sink, k) for k in ("url", "mode") if hasattr(sink, k)}
    info["path"] = str(getattr(sink, "path", "") or "")
    conn.send(("ready", info))
    try:
        while True:
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                return  # the host is gone: close what we can
            if kind == "close":
                break
            errors: list[str] = []
            for topic, stamp_ns, record in payload:
                try:
                    sink.publish(topic, stamp_ns, record)
                except Exception as exc:
                    errors.append(f"{topic}: {exc}")
            if errors:
                with contextlib.suppress(OSError):
                    conn.send(("errors", errors[:10]))
    finally:
        stats: dict[str, Any] = {}
        try:
            sink.close()
            stats = dict(sink.stats()) if hasattr(sink, "stats") else {}
        except Exception as exc:
            stats = {"close_error": repr(exc)}
        with contextlib.suppress(OSError):
            conn.send(("closed", stats))
