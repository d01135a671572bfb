"""Hypothesis fuzzing of the serial decoder and CAN decoding: only typed errors escape."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame
from continuum_wrench.actuation.messages import (
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorStatus,
    DeviceHeartbeat,
    HostHeartbeat,
    LoadCellSample,
)
from continuum_wrench.actuation.serial_codec import (
    SerialDeframer,
    cobs_decode,
    cobs_encode,
    decode_frame,
    encode_frame,
)
from continuum_wrench.errors import ProtocolError

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

counts = st.tuples(*[st.integers(0, 4095)] * 9)
status = st.tuples(*[st.integers(0, 3)] * 9)
positions = st.tuples(*[st.integers(-(1 << 19), (1 << 19) - 1)] * 9)
messages = st.one_of(
    st.builds(LoadCellSample, st.integers(0, 65535), counts, status),
    st.builds(ActuatorSetpoints, positions),
    st.builds(ActuatorFeedback, positions),
    st.builds(
        ActuatorStatus, st.tuples(*[st.integers(0, 2)] * 9), st.tuples(*[st.integers(0, 4)] * 9)
    ),
    st.builds(DeviceHeartbeat, st.integers(0, 255), st.integers(0, 2), st.integers(0, 4)),
    st.builds(HostHeartbeat, st.integers(0, 255)),
)


@FUZZ
@given(st.binary(max_size=600))
def test_cobs_roundtrip(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert cobs_decode(enc) == data


@FUZZ
@given(st.binary(max_size=300))
def test_decode_frame_random_bytes_only_typed_errors(data):
    try:
        decode_frame(data)
    except ProtocolError:
        pass


@FUZZ
@given(st.lists(messages, min_size=1, max_size=5), st.data())
def test_mutated_stream_only_typed_errors_and_no_wrong_message(msgs, data):
    wire = bytearray(b"".join(encode_frame(m) for m in msgs))
    n_mut = data.draw(st.integers(1, 4))
    for _ in range(n_mut):
        i = data.draw(st.integers(0, len(wire) - 1))
        op = data.draw(st.sampled_from(["flip", "set", "delete", "insert"]))
        if op == "flip":
            wire[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "set":
            wire[i] = data.draw(st.integers(0, 255))
        elif op == "delete":
            del wire[i]
        else:
            wire.insert(i, data.draw(st.integers(0, 255)))
    d = SerialDeframer(synced=True)
    chunk = data.draw(st.integers(1, 64))
    out = []
    for k in range(0, len(wire), chunk):
        out += d.feed(bytes(wire[k : k + chunk]))
    # Whatever survives is one of the messages that were sent (CRC-16 + length + type).
    for m in out:
        assert m in msgs
    assert d.stats.messages == len(out)


@FUZZ
@given(st.lists(messages, max_size=5), st.lists(st.binary(max_size=40), max_size=5))
def test_clean_frames_survive_garbage_between(msgs, junk):
    wire = b"\x00"
    for i, m in enumerate(msgs):
        wire += encode_frame(m)
        if i < len(junk):
            wire += junk[i].replace(b"\x00", b"") + b"\x00"
    d = SerialDeframer(synced=True)
    assert d.feed(wire) == msgs


@FUZZ
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_can_random_frames_only_typed_errors(arb_id, payload):
    codec = CanCodec(3)
    frame = CanFrame(arb_id, payload)
    try:
        codec.decode_frame(frame)
    except ProtocolError:
        pass
    dec = CanDecoder(codec)
    dec.feed(frame)  # never raises
    assert dec.stats.frames == 1


@FUZZ
@given(messages, st.data())
def test_can_mutated_frames_decode_or_raise_typed(msg, data):
    codec = CanCodec(3)
    frames = codec.encode(msg)
    dec = CanDecoder(codec)
    out = []
    for f in frames:
        payload = bytearray(f.data)
        if payload and data.draw(st.booleans()):
            payload[data.draw(st.integers(0, len(payload) - 1))] = data.draw(st.integers(0, 255))
        if data.draw(st.booleans()):
            payload = payload[: data.draw(st.integers(0, len(payload)))]
        out += dec.feed(CanFrame(f.arbitration_id, bytes(payload)))
    for m in out:  # any message produced is a valid, validated message
        assert type(m) is type(msg)


@FUZZ
@given(messages)
def test_roundtrip_both_codecs(msg):
    codec = CanCodec(3)
    dec = CanDecoder(codec)
    assert [m for f in codec.encode(msg) for m in dec.feed(f)] == [msg]
    assert decode_frame(encode_frame(msg)[:-1]) == msg
