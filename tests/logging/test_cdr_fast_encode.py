"""The hand-written CDR encoders (and the rosbags generic one) write exactly the bytes of
mcap_ros2's public Writer, read back with the mcap reader."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from continuum_wrench.logging import McapRecorder, RecordingInfo, open_recording
from continuum_wrench.logging.cdr_generic import generic_encoder
from continuum_wrench.logging.topics import TOPICS, check_record

from .records import EVENTS, cycle, scene_cycle, teleop_cycle

PER_SAMPLE = (
    "/wrench/estimate",
    "/sim/truth/wrench",
    "/wrench/estimate/quality",
    "/backbone/state",
    "/loadcell/raw",
    "/robot/configuration",
    "/timing",
)

_f = st.floats(allow_nan=True, allow_infinity=True, width=64)
_f3 = st.lists(_f, min_size=3, max_size=3)
_name = st.text(min_size=0, max_size=12).filter(lambda s: "\x00" not in s)
_u32 = st.integers(0, 2**32 - 1)
_i64 = st.integers(-(2**63), 2**63 - 1)
_stamp = st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1)


@st.composite
def _joint(draw, second: str):
    names = draw(st.lists(_name, max_size=12))
    n = len(names)
    rec = {"name": names, "position": draw(st.lists(_f, min_size=n, max_size=n))}
    if second == "effort":
        rec["effort"] = draw(st.lists(_f, min_size=n, max_size=n))
        return rec
    return {"name": names, "psi_rad": rec["position"]}


RECORDS = {
    "/wrench/estimate": st.fixed_dictionaries({"force_n": _f3, "torque_nm": _f3}),
    "/sim/truth/wrench": st.fixed_dictionaries({"force_n": _f3, "torque_nm": _f3}),
    "/wrench/estimate/quality": st.fixed_dictionaries(
        {
            "valid": st.booleans(),
            "condition": _f,
            "force_bound_n": _f,
            "moment_bound_nm": _f,
            "chi": _f,
        }
    ),
    "/backbone/state": _joint("effort"),
    "/robot/configuration": _joint("psi"),
    "/loadcell/raw": st.fixed_dictionaries(
        {
            "seq": _u32,
            "counts": st.lists(st.integers(0, 0xFFFF), max_size=20),
            "status": st.lists(st.integers(0, 0xFF), max_size=20),
        }
    ),
    "/timing": st.fixed_dictionaries({"arrival_ns": _i64, "published_ns": _i64, "seq": _u32}),
}


def _generic(schema: str, msgdef: str):
    """``msg -> bytes`` as mcap_ros2's public Writer stores them (written, read back)."""

    def encode(msg):
        out = io.BytesIO()
        w = Ros2Writer(out)
        w.write_message("/t", w.register_msgdef(schema, msgdef), msg, log_time=0, publish_time=0)
        w.finish()
        out.seek(0)
        ((_, _, m),) = make_reader(out).iter_messages()
        return bytes(m.data)

    return encode


ALL_RECORDS = {
    **cycle(3, 7_000_000_123),
    "/events": EVENTS[1],
    **teleop_cycle(5),
    **scene_cycle(5),
}
#: the frame and 3D topics (a few per second) are encoded generically only
GENERIC_ONLY = {"/robot/markers", "/loadcell/tare"}


@pytest.mark.parametrize("topic", sorted(ALL_RECORDS))
def test_every_recorded_topic_packs_by_hand_and_generically_to_mcap_ros2s_bytes(topic):
    """Every topic has a hand-written ``cdr_pack``; it and the rosbags generic encoder (the
    recorder's ``fast_encode=False`` and its fallback for a class without one) give the
    bytes mcap_ros2's Writer stores."""
    s = TOPICS[topic]
    msg = check_record(topic, 7_000_000_123, ALL_RECORDS[topic])
    want = _generic(s.schema_name, s.msgdef)(msg)
    if topic not in GENERIC_ONLY:
        assert s.cdr_pack is not None
        assert s.cdr_pack(7_000_000_123, s.coerce(ALL_RECORDS[topic])) == want
    assert generic_encoder(s.schema_name, s.msgdef)(msg) == want


def test_every_recorded_topic_is_covered():
    assert set(ALL_RECORDS) == set(TOPICS)


@pytest.mark.parametrize("topic", PER_SAMPLE)
def test_every_per_sample_topic_has_a_fast_encoder_for_its_msgdef(topic):
    s = TOPICS[topic]
    assert s.cdr_encode is not None and s.msgdef


@pytest.mark.parametrize("topic", PER_SAMPLE)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_fast_encoder_bytes_equal_generic(topic, data):
    s = TOPICS[topic]
    record = data.draw(RECORDS[topic])
    stamp = data.draw(_stamp)
    msg = check_record(topic, stamp, record)
    fast = s.cdr_encode(msg)
    assert fast == _generic(s.schema_name, s.msgdef)(msg)


@pytest.mark.parametrize("topic", PER_SAMPLE)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_record_packed_straight_to_cdr_equals_generic(topic, data):
    """``cdr_pack`` (what the recorder uses: record -> bytes, no message dict) gives the
    generic encoder's bytes of the record's message, for plain mappings and typed records."""
    s = TOPICS[topic]
    record = data.draw(RECORDS[topic])
    stamp = data.draw(_stamp)
    want = _generic(s.schema_name, s.msgdef)(check_record(topic, stamp, record))
    assert s.cdr_pack(stamp, s.coerce(record)) == want


@pytest.mark.parametrize("frame_id", ["", "b", "base", "tool0", "wörld_frame_é"])
def test_fast_encoders_handle_other_frame_ids(frame_id):
    for i, (topic, record) in enumerate(cycle(3, 7_000_000_123).items()):
        s = TOPICS[topic]
        msg = check_record(topic, 7_000_000_123 + i, record)
        if "header" in msg:
            msg["header"]["frame_id"] = frame_id
        fast = s.cdr_encode(msg)
        assert fast == _generic(s.schema_name, s.msgdef)(msg), topic


T0 = 5_000_000_000
INFO = RecordingInfo(
    robot_config_toml="[robot]\nn_segments = 3\n",
    calibration_toml="[calibration]\noffset_counts = [1, 2, 3]\n",
    software_version="9.9.9-test",
    run_params={"rate_hz": 1000},
)


def _write(path, fast: bool, n: int = 250):
    expected = []
    with McapRecorder(
        path, INFO, attachments={"x.bin": b"\x01\x02"}, fast_encode=fast, chunk_size=4096
    ) as rec:
        for i in range(n):
            stamp = T0 + i * 1_000_000
            for topic, record in cycle(i, stamp).items():
                rec.publish(topic, stamp, record)
                expected.append((topic, stamp, record))
            if i % 100 == 0:
                rec.publish("/events", stamp, EVENTS[0])
                expected.append(("/events", stamp, EVENTS[0]))
    return expected


def _same(a, b):
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, Mapping):
        return set(a) == set(b) and all(_same(a[k], b[k]) for k in a)
    return a == b


def _summary(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {(s.name, s.encoding, bytes(s.data)) for s in summary.schemas.values()}
        channels = {
            (c.topic, c.message_encoding, summary.schemas[c.schema_id].name)
            for c in summary.channels.values()
        }
        meta = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        atts = [(a.name, a.media_type, bytes(a.data)) for a in reader.iter_attachments()]
        raw = [
            (c.topic, m.log_time, m.sequence, bytes(m.data)) for _, c, m in reader.iter_messages()
        ]
    return schemas, channels, meta, atts, raw


def test_fast_written_file_reads_back_identically(tmp_path):
    fast_path, slow_path = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    expected = _write(fast_path, fast=True)
    _write(slow_path, fast=False)

    # same schemas, channels, metadata keys, attachments and message bytes as the generic path
    f_sch, f_ch, f_meta, f_att, f_raw = _summary(fast_path)
    s_sch, s_ch, s_meta, s_att, s_raw = _summary(slow_path)
    assert f_sch == s_sch and f_ch == s_ch
    assert [(n, sorted(m)) for n, m in f_meta] == [(n, sorted(m)) for n, m in s_meta]
    assert f_att == s_att
    assert f_raw == s_raw

    with open_recording(fast_path) as rec:
        got = list(rec.iter())
    assert len(got) == len(expected)
    for (t, ts, r), (et, ets, er) in zip(got, expected, strict=True):
        assert (t, ts) == (et, ets)
        assert type(r) is TOPICS[t]  # the topic's typed record, from the fast decoder
        assert _same(r, {k: er[k] for k in r}), t

    with open(fast_path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        decoded = list(reader.iter_decoded_messages())
    assert len(decoded) == len(expected)
    for (_, channel, message, msg), (et, ets, er) in zip(decoded, expected, strict=True):
        assert channel.topic == et and message.log_time == ets
        assert message.publish_time == ets  # foxglove-sdk: publish time = log time
        if et != "/timing" and et != "/events":
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == ets
            # a wrench's frame has its moment point as origin (docs/logging.md, Frames)
            frames = {"/teleop/feedback": "master"}
            wrench = et in ("/wrench/estimate", "/sim/truth/wrench")
            assert msg.header.frame_id == ("wrench_point" if wrench else frames.get(et, "base"))
        back = TOPICS[et].from_message(msg)
        assert type(back) is TOPICS[et]
        assert _same(back, {k: er[k] for k in back}), et
