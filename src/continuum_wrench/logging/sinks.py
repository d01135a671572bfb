"""The Sink interface, a threaded bounded-queue wrapper, and a fan-out of several sinks.

A sink receives ``publish(topic, stamp_ns, record)`` calls and is closed once. The service
never calls a slow sink directly: ``QueuedSink`` appends each record to a bounded queue
(no lock, no wake-up per record) and a worker thread feeds the inner sink in batches a few
milliseconds apart. A full queue drops the record
and counts it per topic; an inner sink that raises is counted (``errors``, ``last_error``)
and keeps receiving records, except after a ``RecordingStoppedError``, which marks the sink
failed: later records are dropped (and counted) without calling it again. Nothing is ever
lost silently: ``stats()`` reports every record as written, dropped or errored.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Protocol, runtime_checkable

from continuum_wrench.errors import InputError, RecordingStoppedError

__all__ = [
    "YIELD_S",
    "ErrorCallback",
    "FanOut",
    "IdleTimeSink",
    "QueuedSink",
    "Sink",
]


@runtime_checkable
class Sink(Protocol):
    """Anything that takes records: ``publish`` per record, ``close`` once at the end."""

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None: ...

    def close(self) -> None: ...


_STOP = object()

#: how long a sink worker sleeps every ``yield_every`` records (releasing the interpreter
#: lock). Measured on the 2-core VM with sim://, recording and view: 0 (a bare release)
#: gave a loop latency p99 of 7-12 ms, a real 20 us sleep 24-29 ms (the worker then runs
#: longer and more often behind the loop).
YIELD_S = 0.0

#: Called from the worker thread as ``on_error(sink_name, error)`` on the first error of
#: each exception type and on the error that stops a sink. Use
#: ``loop.call_soon_threadsafe`` inside it to reach an asyncio loop.
ErrorCallback = Callable[[str, BaseException], None]


class _BoundedQueue:
    """What both queue wrappers share: the bounded deque in front of ``inner``, its per-topic
    counters, the error bookkeeping (``RecordingStoppedError`` fails the sink for good) and
    the ``stats()`` layout. Subclasses decide who feeds the inner sink and when."""

    def __init__(
        self,
        inner: Sink,
        maxsize: int = 10_000,
        *,
        name: str | None = None,
        on_error: ErrorCallback | None = None,
        topics: Iterable[str] | None = None,
        admit: Callable[[str, int], bool] | None = None,
    ) -> None:
        if maxsize < 1:
            raise InputError(f"maxsize must be >= 1, got {maxsize}")
        self.inner = inner
        #: ``(topic, stamp_ns) -> bool`` asked before a record is queued (a display's
        #: thinning: ``ChildProcessSink.thinning``); a record it refuses is not queued
        self._admit = admit
        self.name = name or type(inner).__name__
        self.maxsize = maxsize
        self.topics = None if topics is None else frozenset(topics)
        self._items: deque[tuple[str, int, Mapping[str, Any]]] = deque()
        self._on_error = on_error
        self._published: Counter[str] = Counter()
        self._dropped: Counter[str] = Counter()  # by the publishing thread only
        #: by the side that takes records off the queue (QueuedSink's worker, IdleTimeSink's
        #: run_pending and close), under ``_lock``
        self._dropped_taken: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._written = 0
        self._errors = 0
        self._error_types: set[type] = set()
        self._last_error: BaseException | None = None
        self._failed: BaseException | None = None
        self._closing = False
        self._closed = False

    def _accept(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> bool:
        """Queue one record (True); a full queue or a closed/failed sink counts a drop."""
        if self.topics is not None and topic not in self.topics:
            return False
        if self._admit is not None and not self._admit(topic, stamp_ns):
            return False  # as a topic not taken: neither published nor dropped here
        self._published[topic] += 1
        if self._closing or self._failed is not None or len(self._items) >= self.maxsize:
            self._dropped[topic] += 1
            return False
        self._items.append((topic, stamp_ns, record))
        return True

    def _drop_queued(self) -> None:
        """Count what is still queued as dropped, emptying the queue (at the end: a record
        published by another thread while closing is counted, not stranded)."""
        while True:
            try:
                topic = self._items.popleft()[0]
            except IndexError:
                return
            with self._lock:
                self._dropped_taken[topic] += 1

    @property
    def failed(self) -> BaseException | None:
        """The error that stopped the inner sink for good, or None."""
        return self._failed

    def _count_error(self, exc: BaseException) -> bool:
        """Count an error of the inner sink; True if ``on_error`` should hear of it."""
        self._errors += 1
        self._last_error = exc
        first = type(exc) not in self._error_types
        self._error_types.add(type(exc))
        if isinstance(exc, RecordingStoppedError):
            self._failed = exc
            first = True
        return first

    def _report(self, exc: BaseException, first_of_kind: bool) -> None:
        if self._on_error is not None and first_of_kind:
            try:
                self._on_error(self.name, exc)
            except Exception:  # a broken callback must not break the caller or the worker
                pass

    def _stats(self, dropped: Counter[str], written: int, **extra: Any) -> dict[str, Any]:
        return {
            "name": self.name,
            "published": sum(self._published.values()),
            "written": written,
            "dropped": sum(dropped.values()) + int(extra.get("dropped_by_inner", 0)),
            "dropped_by_topic": dict(dropped),
            **extra,
            "errors": self._errors,
            "last_error": None if self._last_error is None else repr(self._last_error),
            "failed": None if self._failed is None else str(self._failed),
            "queued": len(self._items),
        }


class QueuedSink(_BoundedQueue):
    """Runs ``inner`` in its own thread behind a queue of at most ``maxsize`` records.

    ``publish`` never blocks and takes no lock: it appends to a deque (or counts a drop when
    ``maxsize`` records wait). Call it from one thread (the service loop). The worker
    sleeps while there is nothing to do; the first record after that wakes it, and it
    waits ``drain_period_s`` for a batch to gather, then writes everything waiting, letting
    other threads in every ``yield_every`` records: at 1 kHz a queue that woke its worker
    for every record would hand the interpreter lock back and forth thousands of times a
    second and delay the loop. ``topics``, if given, is the set of topics the inner sink
    wants; others are not queued at all (and not counted). ``close(timeout)`` lets the
    worker drain what is queued (for as long as it makes progress), closes the inner sink
    and joins the thread; records still queued when a stuck inner sink has made no
    progress for ``timeout`` are counted as dropped.
    """

    def __init__(
        self,
        inner: Sink,
        maxsize: int = 10_000,
        *,
        drain_period_s: float = 0.005,
        yield_every: int = 16,
        on_thread_start: Callable[[], None] | None = None,
        name: str | None = None,
        on_error: ErrorCallback | None = None,
        topics: Iterable[str] | None = None,
    ) -> None:
        if not drain_period_s > 0:
            raise InputError(f"drain_period_s must be > 0, got {drain_period_s}")
        super().__init__(inner, maxsize, name=name, on_error=on_error, topics=topics)
        self._period = float(drain_period_s)
        self._yield_every = max(1, int(yield_every))
        self._kick = threading.Event()  # set by publish() when the worker idles, and by close()
        self._idle = False
        self._dropped_abandoned: Counter[str] = Counter()  # by close() only
        self._in_flight: str | None = None  # topic of the record inside inner.publish
        self._abandoned = False
        self._on_thread_start = on_thread_start
        self._thread = threading.Thread(target=self._run, name=f"sink-{self.name}", daemon=True)
        self._thread.start()

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """Queue one record; a full queue or a closed/failed sink counts a drop."""
        if self._accept(topic, stamp_ns, record) and self._idle:
            self._idle = False  # the worker sleeps until there is work: wake it (once)
            self._kick.set()

    def stats(self) -> dict[str, Any]:
        """published/written/dropped/errors counts, last error text, queue depth."""
        with self._lock:
            dropped = self._dropped + self._dropped_taken + self._dropped_abandoned
            return self._stats(dropped, self._written)

    def close(self, timeout: float | None = 5.0) -> None:
        """Drain, close the inner sink and join the worker.

        Waits as long as the worker makes progress; after ``timeout`` s without any, what
        is still queued is counted as dropped and the worker is left behind."""
        if self._closed:
            return
        self._closed = True
        self._closing = True
        self._kick.set()
        # a worker that is still writing a backlog is waited for; one that has written
        # nothing for ``timeout`` seconds is stuck (a blocked inner sink) and is abandoned
        progress, last = self._progress(), time.monotonic()
        while True:
            self._thread.join(0.2 if timeout is None else min(0.2, timeout))
            if not self._thread.is_alive():
                return
            now = time.monotonic()
            if self._progress() != progress:
                progress, last = self._progress(), now
            elif timeout is not None and now - last >= timeout:
                break
        self._abandon()

    def _progress(self) -> tuple[int, int]:
        return self._written + self._errors, len(self._items)

    def _abandon(self) -> None:
        """The inner sink is stuck: count whatever is still queued, and the record stuck
        inside it, as dropped (on the closing thread: a counter of its own)."""
        self._abandoned = True
        with self._lock:
            stuck = self._in_flight
            if stuck is not None:
                self._dropped_abandoned[stuck] += 1
                self._in_flight = None
            while True:
                try:
                    topic = self._items.popleft()[0]
                except IndexError:
                    return
                self._dropped_abandoned[topic] += 1

    def _run(self) -> None:
        if self._on_thread_start is not None:
            self._on_thread_start()
        items = self._items
        inner = self.inner
        every = self._yield_every
        while True:
            if not items and not self._closing:
                # idle: sleep until publish() or close() kicks (no polling while idle)
                self._idle = True
                if not items and not self._closing:
                    self._kick.wait()
                self._idle = False
                self._kick.clear()
                if not self._closing:
                    time.sleep(self._period)  # let a batch gather
            n = 0
            while items and not self._abandoned:
                try:
                    topic, stamp_ns, record = items.popleft()
                except IndexError:
                    break
                n += 1
                if n % every == 0:
                    time.sleep(YIELD_S)  # let the loop thread take the interpreter lock
                if self._failed is not None:
                    with self._lock:
                        self._dropped_taken[topic] += 1
                    continue
                self._in_flight = topic
                try:
                    inner.publish(topic, stamp_ns, record)
                except Exception as exc:
                    with self._lock:
                        if self._in_flight is None:  # close() counted it as dropped
                            continue
                        self._in_flight = None
                        first = self._count_error(exc)
                    self._report(exc, first)
                else:
                    with self._lock:  # exactly one of this and _abandon() counts it
                        if self._in_flight is not None:
                            self._in_flight = None
                            self._written += 1
            if self._abandoned or (self._closing and not items):
                break
        self._drop_queued()
        try:  # also after an abandonment, if the stuck sink came back: finish its file
            inner.close()
        except Exception as exc:
            with self._lock:
                self._errors += 1
                self._last_error = exc
            self._report(exc, True)


#: how many records an IdleTimeSink hands on between two looks at ``congested`` (the MCAP
#: recorder's disk backlog): the look costs more than a record's queueing
CONGESTION_EVERY = 16


class IdleTimeSink(_BoundedQueue):
    """Runs ``inner`` in the publishing thread, in the slices of time it gives away.

    ``publish`` appends to a bounded deque exactly as :class:`QueuedSink` does (a full queue
    drops the record and counts it per topic). Nothing runs until the owner calls
    :meth:`run_pending` with a time budget: the acquisition loop does, after each cycle's
    estimate is published (so the work never sits between a sample and its estimate). A
    worker thread would compete with the loop for the interpreter lock: measured on the
    2-core VM, a worker holding the lock 25 us per record raised the loop's latency p99
    from 1.0 to 4.5 ms whatever the switch interval. The inner sink must therefore never
    block (the MCAP recorder hands its file writes to a thread of its own); an inner sink
    that reports ``congested`` gets its records dropped and counted instead. Errors are
    counted as in :class:`QueuedSink` (``RecordingStoppedError`` fails the sink) and
    reported through ``on_error`` from the calling thread. ``close()`` writes what is still
    queued (no budget) and closes the inner sink.
    """

    #: records queued since the last run_pending (the constructor is the base class's)
    _new = 0

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """Queue one record; a full queue or a closed/failed sink counts a drop."""
        if self._accept(topic, stamp_ns, record):
            self._new += 1

    @property
    def pending(self) -> int:
        """Records queued and not yet handed to the inner sink."""
        return len(self._items)

    def run_pending(self, budget_s: float | None, keep_up: int = 0) -> int:
        """Hand queued records to the inner sink for at most ``budget_s`` (None: all).

        At least one record, and with ``keep_up`` at least as many as were queued since the
        last call (but no more than ``keep_up``): a caller with no time to spare still keeps
        the queue from growing. Returns how many records it took off the queue (written,
        dropped or errored)."""
        items, inner = self._items, self.inner
        need = max(1, min(self._new, keep_up))
        self._new = 0
        end = None if budget_s is None else time.perf_counter_ns() + int(budget_s * 1e9)
        clock = time.perf_counter_ns
        publish = inner.publish
        n = written = 0
        congested = False
        try:
            while items:
                if end is not None and n >= need and clock() >= end:
                    break
                if not n % CONGESTION_EVERY:  # the inner sink's state, every few records
                    # at close a congested inner sink is waited for (its close drains it)
                    congested = not self._closing and getattr(inner, "congested", False)
                topic, stamp_ns, record = items.popleft()
                n += 1
                if congested or self._failed is not None:
                    with self._lock:
                        self._dropped_taken[topic] += 1
                    continue
                try:
                    publish(topic, stamp_ns, record)
                except Exception as exc:
                    self._error(exc)
                else:
                    written += 1
        finally:
            self._written += written
        return n

    def _error(self, exc: BaseException) -> None:
        self._report(exc, self._count_error(exc))

    def close(self, timeout: float | None = None) -> None:
        """Write what is queued, then close the inner sink (idempotent).

        ``timeout`` is accepted for symmetry with :class:`QueuedSink`; the inner sink never
        blocks, so there is nothing to give up on."""
        if self._closed:
            return
        self._closed = True
        self._closing = True  # from now on publish() counts drops
        self.run_pending(None)
        try:
            self.inner.close()
        except Exception as exc:
            self._error(exc)
        self._drop_queued()

    def stats(self) -> dict[str, Any]:
        """published/written/dropped/errors counts, last error text, queue depth."""
        with self._lock:
            dropped = self._dropped + self._dropped_taken
        # an inner sink that drops what it accepted (a viewer child that fell behind) says
        # so in its own stats: those records count as dropped, not written
        inner_stats = getattr(self.inner, "stats", None)
        extra = inner_stats() if callable(inner_stats) else {}
        inner_dropped = int(extra.get("dropped", 0)) if isinstance(extra, dict) else 0
        inner_dropped = min(inner_dropped, self._written)
        return self._stats(dropped, self._written - inner_dropped, dropped_by_inner=inner_dropped)


class FanOut:
    """Publishes every record to several sinks (normally ``QueuedSink`` instances)."""

    def __init__(self, sinks: Iterable[Sink]) -> None:
        self.sinks = list(sinks)

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        for sink in self.sinks:
            sink.publish(topic, stamp_ns, record)

    def close(self, timeout: float | None = 5.0) -> None:
        """Close every sink, each within ``timeout`` s if it supports one."""
        for sink in self.sinks:
            if isinstance(sink, (QueuedSink, IdleTimeSink)):
                sink.close(timeout)
            else:
                sink.close()

    def stats(self) -> list[dict[str, Any]]:
        """``stats()`` of each sink that has them."""
        return [s.stats() for s in self.sinks if hasattr(s, "stats")]

    @property
    def dropped(self) -> int:
        """Total records dropped across the queued sinks."""
        return sum(
            s.stats()["dropped"] for s in self.sinks if isinstance(s, (QueuedSink, IdleTimeSink))
        )
