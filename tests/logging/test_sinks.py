"""QueuedSink and FanOut with real sinks: blocked, raising and stopped inner sinks."""

from __future__ import annotations

import threading

import pytest

from continuum_wrench.errors import InputError, RecordingStoppedError
from continuum_wrench.logging import (
    FanOut,
    IdleTimeSink,
    McapRecorder,
    QueuedSink,
    Sink,
    TopicRecord,
    open_recording,
)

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


def _same(got, want) -> bool:
    """Records compare equal, floats to 1e-9 relative (as an MCAP round trip keeps them); a
    record read back is its topic's typed record, with the published keys."""
    if isinstance(want, dict):
        return (
            isinstance(got, TopicRecord)
            and set(got) == set(want)
            and all(_same(got[k], want[k]) for k in want)
        )
    if isinstance(want, list | tuple):
        return len(got) == len(want) and all(_same(g, w) for g, w in zip(got, want, strict=True))
    if isinstance(want, float):
        return got == pytest.approx(want, rel=1e-9, abs=1e-15)
    return got == want


def _assert_holds_the_cycles(path, n: int) -> None:
    """The recording at ``path`` holds exactly cycles 0..n-1 of ``records.cycle``, stamped
    1 s + i ms, every record with the values that were published."""
    seen = 0
    with open_recording(path) as r:
        assert set(r.counts.values()) == {n} and len(r.counts) == 7
        for topic, stamp, record in r.iter():
            i, rest = divmod(stamp - 1_000_000_000, 1_000_000)
            assert rest == 0 and 0 <= i < n, (topic, stamp)
            assert _same(record, cycle(i, stamp)[topic]), (topic, i, record)
            seen += 1
    assert seen == 7 * n


def test_protocol():
    assert isinstance(Blocking(), Sink) and not isinstance(object(), Sink)
    for sink in (QueuedSink(Blocking(), 1), IdleTimeSink(Blocking(), 1), FanOut([])):
        assert isinstance(sink, Sink)
        sink.close()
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
    _assert_holds_the_cycles(path, 500)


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


# -------------------------------------------------------------------------- IdleTimeSink
class Slow:
    """Takes ``cost_s`` of the caller's time per record (an encoder), remembers the thread."""

    def __init__(self, cost_s: float = 0.0) -> None:
        self.cost_s, self.got, self.threads, self.closed = cost_s, [], set(), False
        self.congested = False

    def publish(self, topic, stamp_ns, record):
        import time

        end = time.perf_counter() + self.cost_s
        while time.perf_counter() < end:
            pass
        self.got.append((topic, stamp_ns))
        self.threads.add(threading.current_thread().name)

    def close(self):
        self.closed = True


def test_idle_time_sink_works_only_when_given_time_and_within_the_budget():
    inner = Slow(cost_s=0.001)
    s = IdleTimeSink(inner, maxsize=1000, topics={"/timing"})
    for i in range(50):
        s.publish("/timing", i, {})
        s.publish("/wrench/estimate", i, {})  # not one of its topics: not queued, not counted
    assert inner.got == [] and s.pending == 50  # nothing runs in publish()
    n = s.run_pending(0.0045)  # each record takes >= 1 ms: the budget stops it by the 5th
    assert 1 <= n <= 5 and len(inner.got) == n and s.pending == 50 - n
    assert s.run_pending(0.0) == 1  # a zero budget still makes progress
    s.close()
    assert inner.closed and [t for _, t in inner.got] == list(range(50))  # in order, all
    assert inner.threads == {threading.current_thread().name}  # the caller's own thread
    st = s.stats()
    assert st["published"] == 50 and st["written"] == 50 and st["dropped"] == 0


def test_idle_time_sink_counts_drops_when_full_or_when_the_inner_sink_is_congested():
    inner = Slow()
    s = IdleTimeSink(inner, maxsize=10)
    for i in range(25):
        s.publish("/timing", i, {})
    inner.congested = True  # e.g. the recorder's disk thread is far behind
    s.run_pending(0.001)
    inner.congested = False
    for i in range(5):
        s.publish("/timing", 100 + i, {})
    s.close()
    st = s.stats()
    assert st["published"] == 30
    assert st["dropped"] == st["dropped_by_topic"]["/timing"] == 15 + 10  # full, congested
    assert st["written"] == 5 and [t for _, t in inner.got] == [100, 101, 102, 103, 104]


def test_idle_time_sink_errors_are_counted_and_a_stopped_recording_fails_it():
    errors = []
    s = IdleTimeSink(
        Raising(RecordingStoppedError("disk full"), every=5),
        1000,
        on_error=lambda n, e: errors.append((n, e)),
        name="mcap",
    )
    for i in range(20):
        s.publish("/timing", i, {})
    s.run_pending(None)
    s.publish("/timing", 99, {})  # after the failure: dropped at once
    s.close()
    st = s.stats()
    assert st["written"] == 4 and st["errors"] == 1 and st["dropped"] == 16
    assert st["failed"] == "disk full" and isinstance(s.failed, RecordingStoppedError)
    assert [n for n, _ in errors] == ["mcap"]

    other = IdleTimeSink(
        Raising(ValueError("bad"), every=2), 100, on_error=lambda n, e: errors.append((n, e))
    )
    for i in range(10):
        other.publish("/timing", i, {})
    other.close()
    st = other.stats()
    assert st["written"] == 5 and st["errors"] == 5 and st["failed"] is None
    assert len(errors) == 2  # reported once per kind of error


def test_idle_time_sink_drives_a_real_recorder_whose_writes_run_in_their_own_thread(tmp_path):
    path = tmp_path / "idle.mcap"
    rec = McapRecorder(path, chunk_size=4096)
    s = IdleTimeSink(rec, 100_000, name="mcap")
    for k in range(300):
        stamp = 1_000_000_000 + k * 1_000_000
        for topic, record in cycle(k, stamp).items():
            s.publish(topic, stamp, record)
        s.run_pending(0.0003)
    s.close()
    assert s.stats()["dropped"] == 0 and s.stats()["errors"] == 0
    with open_recording(path) as r:
        assert r.complete
    _assert_holds_the_cycles(path, 300)


class DropsHalf:
    """Accepts every record and then keeps only every other one (a viewer falling behind)."""

    def __init__(self) -> None:
        self.n = 0

    def publish(self, topic, stamp_ns, record):
        self.n += 1

    def stats(self):
        return {"dropped": self.n // 2}

    def close(self):
        pass


def test_idle_time_sink_counts_what_its_inner_sink_dropped_once_and_as_dropped():
    s = IdleTimeSink(DropsHalf(), 100)
    for i in range(10):
        s.publish("/timing", i, {})
    s.close()
    st = s.stats()
    assert st["published"] == 10 and st["dropped_by_inner"] == 5
    assert st["written"] == 5 and st["dropped"] == 5
    assert st["written"] + st["errors"] + st["dropped"] == st["published"]


def test_idle_time_sink_counts_records_published_while_it_closes():
    s = IdleTimeSink(Slow(), 100)
    s.publish("/timing", 0, {})
    s.close()
    s.publish("/timing", 1, {})  # after close: counted as dropped at once
    st = s.stats()
    assert st["published"] == 2 and st["written"] == 1 and st["dropped"] == 1


def test_idle_time_sink_keeps_up_with_what_arrived_even_without_time_to_spare():
    inner = Slow()
    s = IdleTimeSink(inner, 10_000)
    for i in range(30):
        s.publish("/timing", i, {})
    assert s.run_pending(0.0, keep_up=64) == 30  # all that arrived since the last turn
    for i in range(100):
        s.publish("/timing", 100 + i, {})
    assert s.run_pending(0.0, keep_up=64) == 64  # capped: no unbounded burst
    assert s.run_pending(0.0, keep_up=64) == 1  # nothing new since: one, as without keep_up
    s.close()
    assert len(inner.got) == 130
