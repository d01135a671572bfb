"""Round trips through real MCAP files, read back with this package and with mcap itself."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from continuum_wrench.errors import BadRecordError, RecordingError, UnknownTopicError
from continuum_wrench.logging import (
    TOPICS,
    McapRecorder,
    RecordingInfo,
    open_recording,
    recording_files,
)
from continuum_wrench.logging.mcap_format import MAX_CHUNK_SIZE

from .records import EVENTS, cycle, scene_cycle, teleop_cycle

INFO = RecordingInfo(
    robot_config_toml="[robot]\nn_segments = 3\nlength_m = [0.1, 0.1, 0.1]\n",
    calibration_toml="[calibration]\noffset_counts = [1, 2, 3]\n",
    software_version="9.9.9-test",
    run_params={"rate_hz": 1000, "backend": "sim://", "scenario": None},
)
T0 = 5_000_000_000


def _write(path, n=300, **kw):
    expected = []
    with McapRecorder(
        path, INFO, attachments={"scenario.toml": "[load]\nmass_kg = 0.005\n"}, **kw
    ) as rec:
        for i in range(n):
            stamp = T0 + i * 1_000_000
            for topic, record in cycle(i, stamp).items():
                rec.publish(topic, stamp, record)
                expected.append((topic, stamp, record))
            if i % 100 == 0:
                ev = EVENTS[(i // 100) % len(EVENTS)]
                rec.publish("/events", stamp, ev)
                expected.append(("/events", stamp, ev))
                for topic, record in {**teleop_cycle(i), **scene_cycle(i)}.items():
                    rec.publish(topic, stamp, record)
                    expected.append((topic, stamp, record))
    return expected


def _same(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-12, atol=1e-15))
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_every_topic_round_trips_bit_for_bit(tmp_path):
    path = tmp_path / "run.mcap"
    expected = _write(path)
    with open_recording(path) as rec:
        assert rec.complete and not rec.truncated
        got = list(rec.iter())
        info = rec.info
        counts = rec.counts
        assert rec.attachments["scenario.toml"] == b"[load]\nmass_kg = 0.005\n"
    assert set(t for t, _, _ in got) == set(TOPICS)
    assert len(got) == len(expected)
    for (t1, s1, r1), (t2, s2, r2) in zip(expected, got, strict=True):
        assert (t1, s1) == (t2, s2)
        assert set(r2) == set(r1) == set(TOPICS[t1].record_keys)
        for key in r1:
            if t1 == "/robot/markers":  # a display topic: the arrow gives the force back to
                # rounding (its tip is start + ARROW_M_PER_N * force), the rest exactly
                assert np.allclose(np.asarray(r1[key], float), np.asarray(r2[key], float)), key
                continue
            assert _same(r1[key], r2[key]), (t1, key, r1[key], r2[key])
    assert info == INFO
    assert counts["/wrench/estimate"] == 300 and counts["/events"] == 3


def test_standard_mcap_reader_decodes_the_file_without_this_package(tmp_path):
    path = tmp_path / "run.mcap"
    _write(path, n=50)
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert schemas["/wrench/estimate"] == "geometry_msgs/msg/WrenchStamped"
        assert schemas["/backbone/state"] == "sensor_msgs/msg/JointState"
        assert schemas["/robot/configuration"] == "sensor_msgs/msg/JointState"
        assert schemas["/events"] == "rcl_interfaces/msg/Log"
        assert schemas["/sim/truth/wrench"] == "geometry_msgs/msg/WrenchStamped"
        msgs = {}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            msgs.setdefault(channel.topic, (message, decoded))
        message, w = msgs["/wrench/estimate"]
        assert w.header.frame_id == "wrench_point"  # origin at the moment point
        assert w.header.stamp.sec * 10**9 + w.header.stamp.nanosec == message.log_time == T0
        _, js = msgs["/backbone/state"]
        assert js.name[0] == "s1b1" and len(js.effort) == 9 and js.velocity == []
        _, log = msgs["/events"]
        assert (log.level, log.name, log.msg) == (
            20,
            "continuum_wrench",
            "run.start: recording started",
        )
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["continuum_wrench"]["software_version"] == "9.9.9-test"
        names = {a.name for a in reader.iter_attachments()}
        assert {"robot.toml", "calibration.toml", "scenario.toml"} <= names
        for idx in summary.chunk_indexes:
            # a chunk closes once it exceeds chunk_size, so at most one message more
            assert idx.uncompressed_size <= MAX_CHUNK_SIZE + 1024


def test_unknown_topic_and_bad_record_are_typed_errors_and_leave_the_file_valid(tmp_path):
    path = tmp_path / "bad.mcap"
    with McapRecorder(path, INFO) as rec:
        with pytest.raises(UnknownTopicError, match="/wrench/estimat'"):
            rec.publish("/wrench/estimat", T0, {"force_n": [0, 0, 0], "torque_nm": [0, 0, 0]})
        with pytest.raises(BadRecordError, match="torque_nm"):
            rec.publish("/wrench/estimate", T0, {"force_n": [0, 0, 0]})
        with pytest.raises(BadRecordError, match="3 values"):
            rec.publish("/wrench/estimate", T0, {"force_n": [0, 0], "torque_nm": [0, 0, 0]})
        with pytest.raises(BadRecordError, match="counts"):
            rec.publish("/loadcell/raw", T0, {"seq": 1, "counts": [70000], "status": [0]})
        with pytest.raises(BadRecordError, match="level"):
            rec.publish("/events", T0, {"level": "loud", "code": "x", "text": "y"})
        with pytest.raises(BadRecordError, match="stamp_ns"):
            rec.publish("/timing", 1.5, {"arrival_ns": 1, "published_ns": 2, "seq": 3})
        rec.publish("/robot/shape", T0, {"points": [[0, 0, 0], [0, 0, 0.1]]})
        rec.publish("/wrench/estimate", T0, {"force_n": [1, 2, 3], "torque_nm": [4, 5, 6]})
        assert rec.stats()["skipped"] == {"/robot/shape": 1}
    with pytest.raises(RecordingError, match="closed"):
        rec.publish("/wrench/estimate", T0, {"force_n": [1, 2, 3], "torque_nm": [4, 5, 6]})
    with open_recording(path) as r:
        assert list(r.iter()) == [
            ("/wrench/estimate", T0, {"force_n": [1.0, 2.0, 3.0], "torque_nm": [4.0, 5.0, 6.0]})
        ]


def test_topic_selection_and_iter_filter(tmp_path):
    path = tmp_path / "sel.mcap"
    _write(path, n=20, topics=["/loadcell/raw", "/timing"])
    with open_recording(path) as r:
        assert set(r.counts) == {"/loadcell/raw", "/timing"}
        assert {t for t, _, _ in r.iter(topics=["/timing"])} == {"/timing"}
        with pytest.raises(UnknownTopicError):
            list(r.iter(topics=["/nope"]))


def test_rotation_by_size_gives_self_contained_files(tmp_path):
    path = tmp_path / "rot.mcap"
    with McapRecorder(path, INFO, chunk_size=16 * 1024, rotate_bytes=64 * 1024) as rec:
        for i in range(3000):
            stamp = T0 + i * 1_000_000
            for topic, record in cycle(i, stamp).items():
                rec.publish(topic, stamp, record)
    files = recording_files(path)
    assert files == rec.paths and len(files) >= 2
    assert files[0].name == "rot_0001.mcap"
    total = 0
    last = -1
    for f in files:
        with open_recording(f) as r:
            assert r.complete and r.info == INFO
            stamps = [s for _, s, _ in r.iter(topics=["/loadcell/raw"])]
            assert stamps[0] > last
            last = stamps[-1]
            total += r.counts["/loadcell/raw"]
    assert total == 3000


def test_rotation_by_log_time(tmp_path):
    path = tmp_path / "t.mcap"
    with McapRecorder(path, INFO, rotate_s=0.5) as rec:
        for i in range(1200):
            stamp = T0 + i * 1_000_000
            rec.publish("/timing", stamp, cycle(i, stamp)["/timing"])
    counts = []
    for f in rec.paths:
        with open_recording(f) as r:
            counts.append(r.counts["/timing"])
    assert counts == [500, 500, 200]


def test_chunks_are_flushed_by_log_time_even_at_low_rates(tmp_path):
    path = tmp_path / "slow.mcap"
    rec = McapRecorder(path, INFO, flush_interval_s=0.5)
    for i in range(30):  # 10 Hz for 3 s: never fills a chunk
        rec.publish("/events", T0 + i * 100_000_000, EVENTS[0])
    rec.wait_written()  # the file thread has handed the finished chunks to the OS
    # without close(): what is on disk now is what a crash would leave
    with open_recording(path) as r:
        assert r.truncated
        n = r.counts.get("/events", 0)
    rec.close()
    assert n >= 30 - 6  # at most about 0.5 s of log time is still in memory


def test_invalid_recorder_options(tmp_path):
    with pytest.raises(BadRecordError, match="chunk_size"):
        McapRecorder(tmp_path / "x.mcap", chunk_size=1024 * 1024)
    with pytest.raises(BadRecordError, match="compression"):
        McapRecorder(tmp_path / "x.mcap", compression="gzip")
    with pytest.raises(BadRecordError, match="JSON"):
        McapRecorder(tmp_path / "x.mcap", RecordingInfo(run_params={"x": object()}))


def test_fast_replay_decoders_agree_with_the_generic_ros2_decoder(tmp_path):
    from continuum_wrench.logging import Recording

    path = tmp_path / "fast.mcap"
    _write(path, n=200)
    with Recording(path) as fast, Recording(path, fast_decode=False) as generic:
        a, b = list(fast.iter()), list(generic.iter())
    per_100 = len(teleop_cycle(0)) + len(scene_cycle(0))
    assert a == b and len(a) == 200 * 7 + 2 + 2 * per_100


def test_a_failing_file_thread_stops_the_recording_at_the_next_publish(tmp_path):
    import os
    import threading

    from continuum_wrench.errors import RecordingStoppedError

    path = tmp_path / "broken.mcap"
    rec = McapRecorder(path, INFO, chunk_size=1024)
    stream = rec._file.stream
    os.close(stream._fd)  # the disk goes away under the file thread: EBADF on its next write
    stream._fd = os.open(os.devnull, os.O_RDONLY)  # a descriptor that refuses writes
    waited = threading.Event()
    raised: list[OSError] = []

    def wait():
        try:
            stream.drain(None)  # must wake on the error, not wait forever
        except OSError as exc:
            raised.append(exc)
        waited.set()

    with pytest.raises(RecordingStoppedError, match="errno"):
        for i in range(2000):  # chunks fill, the thread fails, a later publish raises
            rec.publish("/events", T0 + i * 1_000_000, EVENTS[0])
    t = threading.Thread(target=wait, daemon=True)
    t.start()
    assert waited.wait(10) and len(raised) == 1  # woke, and with the write error
    assert rec.failed is not None and rec.stats()["failed"]
    rec.close()
