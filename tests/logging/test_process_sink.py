"""ChildProcessSink: a real sink (the MCAP recorder) in a child process, thinning, errors."""

from __future__ import annotations

import os
import time

import pytest

from continuum_wrench.errors import BadRecordError, ChildSinkError, InputError
from continuum_wrench.logging import IdleTimeSink, open_recording
from continuum_wrench.logging.process_sink import ChildProcessSink

RECORDER = "continuum_wrench.logging.recorder:McapRecorder"


def _wrench(k: int) -> dict:
    return {"force_n": [0.001 * k, 0.0, 0.0], "torque_nm": [0.0, 0.0, 0.0]}


def test_records_cross_thinned_and_the_file_is_complete(tmp_path):
    path = tmp_path / "child.mcap"
    sink = ChildProcessSink(
        RECORDER,
        {"path": str(path)},
        topics={"/wrench/estimate", "/events"},
        min_period_s={"/wrench/estimate": 0.01},
        batch_s=0.005,
        max_batches=10_000,  # this test publishes 1 s of records at once: keep them all
    )
    assert sink.pid is not None and sink.pid != os.getpid()
    for k in range(1000):  # 1 kHz for 1 s
        stamp = 1_000_000_000 + k * 1_000_000
        sink.publish("/wrench/estimate", stamp, _wrench(k))
        sink.publish("/timing", stamp, {"arrival_ns": stamp, "published_ns": stamp, "seq": k})
    sink.publish("/events", 2_000_000_000, {"level": "info", "code": "X", "text": "done"})
    sink.close()
    with open_recording(path) as rec:
        assert rec.complete
        counts = rec.counts
        forces = [r["force_n"][0] for _t, _s, r in rec.iter(topics=["/wrench/estimate"])]
    assert counts.get("/timing", 0) == 0  # not a topic of this sink: never sent
    assert counts["/wrench/estimate"] == 100 == sink.sent - 1  # one per 10 ms, plus the event
    assert sink.thinned == 900
    assert forces[:3] == pytest.approx([0.0, 0.01, 0.02])


def test_thinned_before_the_queue_gives_the_same_file(tmp_path):
    """The service queues a view in the loop's idle time: with the child's thinning in front
    of the queue (``admit=sink.thinning()``) only what crosses is queued, and the child gets
    the same records as when it thins them itself."""
    path = tmp_path / "child.mcap"
    sink = ChildProcessSink(
        RECORDER,
        {"path": str(path)},
        topics={"/wrench/estimate", "/events"},
        min_period_s={"/wrench/estimate": 0.01},
        batch_s=0.005,
        max_batches=10_000,
    )
    queue = IdleTimeSink(sink, 100_000, topics=sink.topics, admit=sink.thinning())
    for k in range(1000):  # 1 kHz for 1 s
        stamp = 1_000_000_000 + k * 1_000_000
        queue.publish("/wrench/estimate", stamp, _wrench(k))
        queue.publish("/timing", stamp, {"arrival_ns": stamp, "published_ns": stamp, "seq": k})
        assert queue.pending <= 1  # a record in ten is queued at all
        queue.run_pending(None)
    queue.publish("/events", 2_000_000_000, {"level": "info", "code": "X", "text": "done"})
    queue.run_pending(None)
    stats = queue.stats()
    queue.close()
    with open_recording(path) as rec:
        assert rec.complete
        counts = rec.counts
        forces = [r["force_n"][0] for _t, _s, r in rec.iter(topics=["/wrench/estimate"])]
    assert counts["/wrench/estimate"] == 100 and counts.get("/timing", 0) == 0
    assert sink.thinned == 900
    assert stats["published"] == stats["written"] == 101 and stats["dropped"] == 0
    assert forces[:3] == pytest.approx([0.0, 0.01, 0.02])


def test_a_child_behind_costs_counted_drops_never_a_wait(tmp_path):
    path = tmp_path / "behind.mcap"
    sink = ChildProcessSink(RECORDER, {"path": str(path)}, batch_s=0.001, max_batches=2)
    for k in range(3000):  # far faster than the child takes them; publish never waits
        sink.publish("/wrench/estimate", 1_000_000_000 + k * 1_000_000, _wrench(k))
    sink.close()
    with open_recording(path) as rec:
        n = rec.counts.get("/wrench/estimate", 0)
    assert sink.dropped > 0 and n == sink.sent
    assert sink.sent + sink.dropped == 3000
    assert sink.stats()["dropped"] == sink.dropped


def test_a_refused_record_comes_back_as_a_typed_error(tmp_path):
    sink = ChildProcessSink(RECORDER, {"path": str(tmp_path / "bad.mcap")}, batch_s=0.001)
    sink.publish("/wrench/estimate", 1_000, {"force_n": [1.0]})  # wrong length
    with pytest.raises(BadRecordError, match="refused"):
        deadline = time.monotonic() + 60  # a bound against hanging, not a measurement
        k = 0
        while time.monotonic() < deadline:  # the error arrives with a later batch
            sink.publish("/wrench/estimate", 2_000_000 * (k + 1), _wrench(k))
            k += 1
            time.sleep(0.001)  # the poll interval of this bounded wait
        pytest.fail("publish() never raised the child's refusal within 60 s")
    sink.close()


def test_bad_factories_fail_at_construction(tmp_path):
    with pytest.raises(InputError):
        ChildProcessSink("no-colon")
    with pytest.raises(ChildSinkError, match="nosuchmodule"):
        ChildProcessSink("nosuchmodule:Sink")
    with pytest.raises(InputError):  # the recorder's own typed error, raised in the child
        ChildProcessSink(RECORDER, {"path": str(tmp_path / "x.mcap"), "chunk_size": -1})


def test_records_for_a_child_that_died_are_counted_as_dropped(tmp_path):
    import signal

    sink = ChildProcessSink(RECORDER, {"path": str(tmp_path / "dead.mcap")}, batch_s=0.001)
    published = errors = 0

    def publish() -> None:
        nonlocal published, errors
        k, published = published, published + 1
        try:
            sink.publish("/wrench/estimate", 1_000_000_000 + k * 1_000_000, _wrench(k))
        except ChildSinkError:
            errors += 1

    for _ in range(100):
        publish()
    os.kill(sink.pid, signal.SIGKILL)
    deadline = time.monotonic() + 60  # a bound against hanging, not a measurement
    while errors == 0:  # publish() reports the death once it sees it
        assert time.monotonic() < deadline, "publish() never reported the killed child"
        publish()
        time.sleep(0.001)  # the poll interval of this bounded wait
    for _ in range(100):  # and the records after it are counted as dropped
        publish()
    sink.close()  # the death was reported by publish(); close only counts what is left
    # every record publish() took is either sent or counted as dropped
    assert sink.sent + sink.dropped == published and sink.dropped >= 100


def test_a_best_effort_child_runs_at_the_niceness_asked_for(tmp_path):
    with pytest.raises(InputError, match="nice"):
        ChildProcessSink(RECORDER, {"path": str(tmp_path / "n.mcap")}, nice=20)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    sink = ChildProcessSink(RECORDER, {"path": str(tmp_path / "n.mcap")}, nice=7)
    try:
        assert sink.pid is not None
        # the child set it before it said ready
        assert os.getpriority(os.PRIO_PROCESS, sink.pid) == min(19, base + 7)
    finally:
        sink.close()


def test_the_view_child_is_niced(tmp_path):
    from continuum_wrench.logging.rerun_sink import VIEW_NICE, rerun_view_in_child

    base = os.getpriority(os.PRIO_PROCESS, 0)
    view = rerun_view_in_child("save", tmp_path / "v.rrd")
    try:
        assert os.getpriority(os.PRIO_PROCESS, view.pid) == min(19, base + VIEW_NICE)
    finally:
        view.close()
