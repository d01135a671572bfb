"""QueuedSink and FanOut with real sinks: blocked, raising and stopped inner sinks."""

from __future__ import annotations

import threading

import pytest

from continuum_wrench.errors import InputError, RecordingStoppedError
from continuum_wrench.logging import FanOut, McapRecorder, QueuedSink, Sink, open_recording

from .records import cycle


class Blocking:
    """A sink whose publish waits until released (a stuck viewer or disk)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.entered = threading.Event()
        self.got: list[str] = []

    def publish(self, topic, stamp_ns, record):
        self.entered.set()
        self.release.wait()
        self.got.append(topic)

    def close(self):
        pass


class Raising:
    def __init__(self, exc: Exception, every: int = 1) -> None:
        self.exc, self.every, self.n, self.closed = exc, every, 0, False

    def publish(self, topic, stamp_ns, record):
        self.n += 1
        if self.n % self.every == 0:
            raise self.exc

    def close(self):
        self.closed = True


def test_protocol():
    assert isinstance(Blocking(), Sink)
    with pytest.raises(InputError):
        QueuedSink(Blocking(), 0)


def test_blocked_sink_drops_are_counted_per_topic_and_publish_does_not_block():
    inner = Blocking()
    q = QueuedSink(inner, maxsize=10)
    q.publish("/timing", 0, {})
    assert inner.entered.wait(5)  # the worker holds one record inside publish
    for i in range(100):
        q.publish("/timing" if i % 2 else "/wrench/estimate", i, {})
    s = q.stats()
    assert s["published"] == 101
    assert s["dropped"] == 90  # queue of 10 full, the rest counted
    assert sum(s["dropped_by_topic"].values()) == 90
    assert set(s["dropped_by_topic"]) == {"/timing", "/wrench/estimate"}
    inner.release.set()
    q.close(5)
    s = q.stats()
    assert s["written"] == 11 and s["written"] + s["dropped"] == s["published"]
    q.publish("/timing", 0, {})  # after close: counted as a drop, never raises
    assert q.stats()["dropped"] == 91


def test_close_with_a_stuck_sink_returns_and_counts_what_was_queued():
    inner = Blocking()
    q = QueuedSink(inner, maxsize=50)
    for i in range(20):
        q.publish("/timing", i, {})
    assert inner.entered.wait(5)
    q.close(timeout=0.2)
    s = q.stats()
    # the 19 queued and the one stuck inside the inner sink: every record accounted for
    assert s["dropped"] == 20 and s["written"] == 0
    inner.release.set()
    q._thread.join(5)  # the stuck publish returns: it stays counted once, as dropped
    s = q.stats()
    assert s["written"] + s["errors"] + s["dropped"] == s["published"] == 20


def test_failing_sink_does_not_lose_the_other_sinks_data(tmp_path):
    errors = []
    bad = QueuedSink(
        Raising(ValueError("boom"), every=3),
        100,
        name="bad",
        on_error=lambda n, e: errors.append((n, e)),
    )
    path = tmp_path / "ok.mcap"
    good = QueuedSink(McapRecorder(path), 100_000, name="mcap")
    out = FanOut([bad, good])
    for i in range(500):
        stamp = 10**9 + i * 10**6
        for topic, record in cycle(i, stamp).items():
            out.publish(topic, stamp, record)
    out.close(10)
    sb, sg = out.stats()
    handled = sb["written"] + sb["errors"]
    assert handled + sb["dropped"] == sb["published"] == 3500  # every record accounted for
    assert sb["errors"] == handled // 3 > 0
    assert "boom" in sb["last_error"]
    assert len(errors) == 1 and errors[0][0] == "bad"  # reported once per error type
    assert sg["dropped"] == 0 and sg["written"] == 3500 and sg["errors"] == 0
    assert bad.inner.closed
    with open_recording(path) as r:
        assert all(n == 500 for n in r.counts.values()) and len(r.counts) == 7


def test_a_stopped_recording_marks_the_sink_failed_and_later_records_are_dropped():
    errors = []
    q = QueuedSink(
        Raising(RecordingStoppedError("disk full"), every=5),
        1000,
        on_error=lambda n, e: errors.append(e),
    )
    for i in range(20):
        q.publish("/timing", i, {})
    q.close(5)
    s = q.stats()
    assert s["written"] == 4 and s["errors"] == 1 and s["dropped"] == 15
    assert s["failed"] == "disk full" and isinstance(q.failed, RecordingStoppedError)
    assert len(errors) == 1


class Collecting:
    def __init__(self) -> None:
        self.got: list[tuple[str, int]] = []
        self.threads: set[str] = set()

    def publish(self, topic, stamp_ns, record):
        self.got.append((topic, stamp_ns))
        self.threads.add(threading.current_thread().name)

    def close(self):
        pass


def test_topic_filter_and_batched_drain_keep_order_and_account_for_everything():
    inner = Collecting()
    q = QueuedSink(inner, maxsize=100_000, topics={"/a", "/b"}, drain_period_s=0.002)
    sent = []
    for i in range(5000):
        topic = ("/a", "/b", "/c")[i % 3]
        q.publish(topic, i, {})
        if topic != "/c":
            sent.append((topic, i))
    q.close(5)
    s = q.stats()
    assert inner.got == sent  # in order, nothing of /c
    assert s["published"] == s["written"] == len(sent) and s["dropped"] == 0
    assert inner.threads == {f"sink-{q.name}"}  # written by the worker, not the caller
    with pytest.raises(InputError):
        QueuedSink(inner, drain_period_s=0)
