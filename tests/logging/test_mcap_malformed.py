"""Malformed input: truncated, corrupted, wrong schema, missing topics; a mutation fuzz."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from continuum_wrench.errors import LogFormatError, RecordingError
from continuum_wrench.logging import REPLAY_TOPICS, McapRecorder, RecordingInfo, open_recording
from continuum_wrench.logging.topics import JOINT_STATE_MSGDEF

from .records import cycle

T0 = 1_000_000_000


def _recording(path, n=400, **kw):
    with McapRecorder(path, RecordingInfo(robot_config_toml="[r]\n"), **kw) as rec:
        for i in range(n):
            stamp = T0 + i * 1_000_000
            for topic, record in cycle(i, stamp).items():
                rec.publish(topic, stamp, record)
    return path.read_bytes()


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return _recording(tmp_path_factory.mktemp("m") / "good.mcap", chunk_size=16 * 1024)


def _read_all(path):
    with open_recording(path) as r:
        _ = r.counts
        _ = r.info
        return sum(1 for _ in r.iter())


def test_truncated_file_reads_up_to_the_last_complete_chunk(tmp_path, good):
    total = _read_all(_put(tmp_path / "g.mcap", good))
    for frac in (0.3, 0.6, 0.95):
        p = _put(tmp_path / f"cut{frac}.mcap", good[: int(len(good) * frac)])
        with open_recording(p) as r:
            assert r.truncated and r.truncated_at is not None
            assert r.info.robot_config_toml == "[r]\n"
            n = sum(1 for _ in r.iter())
            assert 0 < n <= total
            assert n < total or frac > 0.9  # 5 % off the end cuts only the summary
            assert n == sum(r.counts.values())


def _put(path, data):
    path.write_bytes(data)
    return path


def test_not_an_mcap_file(tmp_path):
    with pytest.raises(LogFormatError, match="empty file"):
        open_recording(_put(tmp_path / "e.mcap", b""))
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        open_recording(_put(tmp_path / "t.mcap", b"[robot]\nn = 3\n" * 10))
    with pytest.raises(RecordingError, match="not found"):
        open_recording(tmp_path / "missing.mcap")


def test_corrupted_chunk_fails_its_crc(tmp_path):
    data = bytearray(_recording(tmp_path / "raw.mcap", compression="none", chunk_size=16 * 1024))
    # flip one byte in the middle of the first chunk's records (uncompressed -> CRC catches it)
    at = data.index(b"s1b1") + 2
    data[at] ^= 0xFF
    p = _put(tmp_path / "crc.mcap", bytes(data))
    with open_recording(p) as r, pytest.raises(LogFormatError, match="CRC"):
        list(r.iter())


def test_corrupted_compressed_chunk(tmp_path, good):
    data = bytearray(good)
    at = data.index(b"zstd") + 40  # inside the first chunk's compressed bytes
    data[at : at + 8] = b"\x00" * 8
    p = _put(tmp_path / "z.mcap", bytes(data))
    with open_recording(p) as r, pytest.raises(LogFormatError, match="chunk at byte"):
        list(r.iter())


def test_wrong_schema_for_a_known_topic(tmp_path):
    p = tmp_path / "wrong.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(
            "sensor_msgs/msg/JointState", SchemaEncoding.ROS2, JOINT_STATE_MSGDEF.encode()
        )
        cid = w.register_channel("/wrench/estimate", MessageEncoding.CDR, sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00" + b"\x00" * 40, 1)
        w.finish()
    with open_recording(p) as r:
        assert r.topics == {"/wrench/estimate": "sensor_msgs/msg/JointState"}
        with pytest.raises(LogFormatError, match="wrong schema on /wrench/estimate"):
            list(r.iter())


def test_undecodable_message_bytes(tmp_path):
    p = tmp_path / "garbage.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(
            "sensor_msgs/msg/JointState", SchemaEncoding.ROS2, JOINT_STATE_MSGDEF.encode()
        )
        cid = w.register_channel("/backbone/state", MessageEncoding.CDR, sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00\xff\xff\xff\x7f", 1)
        w.finish()
    with open_recording(p) as r, pytest.raises(LogFormatError, match="does not decode"):
        list(r.iter())


def test_missing_required_topics_are_named(tmp_path):
    p = tmp_path / "few.mcap"
    with McapRecorder(p) as rec:
        rec.publish("/wrench/estimate", T0, {"force_n": [0, 0, 0], "torque_nm": [0, 0, 0]})
    with pytest.raises(
        LogFormatError, match="missing required topics: /loadcell/raw, /backbone/state"
    ):
        open_recording(p, require=REPLAY_TOPICS)


@settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzz_mutated_bytes_only_raise_log_format_error(tmp_path_factory, good, data):
    buf = bytearray(good)
    n_mut = data.draw(st.integers(1, 6))
    for _ in range(n_mut):
        kind = data.draw(st.sampled_from(["flip", "zero", "cut", "insert"]))
        pos = data.draw(st.integers(0, max(0, len(buf) - 1)))
        if kind == "flip":
            buf[pos] ^= data.draw(st.integers(1, 255))
        elif kind == "zero":
            buf[pos : pos + 8] = b"\xff" * 8 if data.draw(st.booleans()) else b"\x00" * 8
        elif kind == "cut":
            del buf[pos:]
        else:
            buf[pos:pos] = data.draw(st.binary(min_size=1, max_size=16))
        if not buf:
            break
    p = tmp_path_factory.mktemp("fz") / "f.mcap"
    p.write_bytes(bytes(buf))
    try:
        _read_all(p)
    except LogFormatError:
        pass


def test_every_state_the_writer_leaves_between_two_writes_reads(tmp_path):
    """The recorder's writer (foxglove-sdk) writes a chunk's lengths after its data: a process
    killed between any two of its writes leaves a file that reads up to its last complete
    chunk (its unfinished last chunk is the truncated tail, not a LogFormatError)."""
    import io

    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    from continuum_wrench.logging.topics import TOPICS

    class Snapshots:  # a seekable file keeping its bytes after every write
        def __init__(self):
            self.buf, self.states = io.BytesIO(), []

        def write(self, b):
            n = self.buf.write(b)
            self.states.append(self.buf.getvalue())
            return n

        def seek(self, offset, whence=0):
            return self.buf.seek(offset, whence)

        def flush(self):
            pass

    out, ctx = Snapshots(), foxglove.Context()
    opts = MCAPWriteOptions(chunk_size=2048, profile="ros2", compression_threads=0)
    writer = foxglove.open_mcap(out, context=ctx, writer_options=opts)
    s = TOPICS["/timing"]
    schema = foxglove.Schema(name=s.schema_name, encoding="ros2msg", data=s.msgdef.encode())
    channel = foxglove.Channel(s.topic, schema=schema, message_encoding="cdr", context=ctx)
    for i in range(300):
        record = s.coerce({"arrival_ns": i, "published_ns": i, "seq": i})
        channel.log(s.cdr_pack(0, record), log_time=T0 + i)
    writer.close()
    seen = []
    for k, state in enumerate(out.states):
        p = _put(tmp_path / f"s{k}.mcap", state)
        with open_recording(p) as r:
            seen.append(sum(1 for _ in r.iter()))
    assert seen[-1] == 300 and seen == sorted(seen)


@pytest.mark.parametrize("cut_summary", [False, True])
def test_a_corrupted_attachment_fails_its_crc(tmp_path, good, cut_summary):
    """robot.toml's bytes changed on disk: a LogFormatError, never a wrong configuration
    (read through the summary's attachment index, or record by record without summary)."""
    data = bytearray(good)
    at = data.index(b"[r]\n")
    data[at + 1] ^= 0x01  # "[s]" : still valid TOML, so only the CRC tells
    if cut_summary:
        data = data[: int(len(data) * 0.9)]
    with pytest.raises(LogFormatError, match=r"attachment at byte \d+ fails its CRC"):
        open_recording(_put(tmp_path / "att.mcap", bytes(data)))
