"""Hypothesis fuzzing of the serial decoder and CAN decoding: only typed errors escape.

Inputs: random bytes / frames, mutated valid frames, truncated frames, and every message
type / frame id with random payloads. Properties: nothing but ``ProtocolError`` escapes the
frame decoders, the stream decoders (``SerialDeframer.feed``, ``CanDecoder.feed``) never
raise, every input is counted (a message or an error), and no input decodes into a message
that differs from what its bytes say or from what was sent.
"""

from __future__ import annotations

import struct

import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame, load_dbc
from continuum_wrench.actuation.messages import (
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorStatus,
    DeviceCommand,
    DeviceFault,
    DeviceHeartbeat,
    HostHeartbeat,
    LoadCellSample,
)
from continuum_wrench.actuation.serial_codec import (
    MAX_FRAME_BYTES,
    MessageType,
    SerialDeframer,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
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
    st.builds(DeviceCommand, st.integers(1, 3)),
    st.builds(DeviceFault, st.integers(0, 4), st.integers(0, 255)),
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


# ------------------------------------------------------------------ serial: more inputs
SERIAL_TYPES = [v for k, v in vars(MessageType).items() if k.isupper()]


def _raw_frame(mtype: int, payload: bytes) -> bytes:
    """A frame with a valid CRC and length byte around any payload (no delimiter)."""
    body = bytes((mtype, len(payload))) + payload
    return cobs_encode(body + crc16_ccitt_false(body).to_bytes(2, "big"))


@FUZZ
@given(
    st.lists(st.binary(max_size=300) | messages.map(encode_frame), max_size=12),
    st.booleans(),
    st.integers(1, 300),
)
def test_deframer_random_bytes_counts_everything_and_invents_nothing(parts, synced, chunk):
    data = b"".join(parts)
    d = SerialDeframer(synced=synced)
    out = []
    for k in range(0, len(data), chunk):
        out += d.feed(data[k : k + chunk])  # never raises
    s = d.stats
    assert s.messages == len(out)
    assert s.frames == s.messages + s.errors
    # a message comes only from a CRC-valid frame that is literally in the input
    for m in out:
        assert encode_frame(m) in data


@FUZZ
@given(st.sampled_from([*SERIAL_TYPES, 0x00, 0x05, 0x11, 0xFF]), st.binary(max_size=255))
def test_every_serial_type_with_a_random_payload_and_a_valid_crc(mtype, payload):
    frame = _raw_frame(mtype, payload)
    try:
        m = decode_frame(frame)
    except ProtocolError:
        return
    # decoded: the message says exactly what the bytes say (re-encoding gives them back)
    assert encode_frame(m)[:-1] == frame


@FUZZ
@given(st.sampled_from(SERIAL_TYPES), st.data())
def test_every_serial_type_with_a_payload_of_its_own_size(mtype, data):
    """Payloads of the right size for 9 channels: enumerations and ranges are checked."""
    sizes = {0x01: 30, 0x02: 37, 0x03: 37, 0x04: 19, 0x10: 1, 0x20: 1, 0x21: 3, 0x30: 2}
    sizes |= {0x31: 10, 0x40: 4}  # DeviceInfo, SimClock
    payload = bytearray(data.draw(st.binary(min_size=sizes[mtype], max_size=sizes[mtype])))
    if mtype in (0x01,):
        struct.pack_into("<B", payload, 2, 9)  # the channel count byte
    elif mtype in (0x02, 0x03, 0x04):
        payload[0] = 9
    frame = _raw_frame(mtype, bytes(payload))
    try:
        m = decode_frame(frame)
    except ProtocolError:
        return
    assert encode_frame(m)[:-1] == frame


@FUZZ
@given(messages, st.data())
def test_truncated_serial_frames_are_always_rejected(msg, data):
    wire = encode_frame(msg)[:-1]
    cut = data.draw(st.integers(1, len(wire) - 1))
    d = SerialDeframer(synced=True)
    # the truncated frame, then a clean one: the first is dropped and counted, the second
    # (resynchronised on the delimiter) decodes
    out = d.feed(wire[:cut] + b"\x00" + encode_frame(msg))
    assert out == [msg]
    assert d.stats.errors == 1 and d.stats.frames == 2


@FUZZ
@given(messages, st.integers(0, 255), st.data())
def test_frames_without_a_delimiter_are_dropped_as_framing_errors(msg, filler, data):
    junk = bytes([filler or 1]) * data.draw(st.integers(MAX_FRAME_BYTES + 1, 2 * MAX_FRAME_BYTES))
    d = SerialDeframer(synced=True)
    out = d.feed(junk) + d.feed(b"\x00" + encode_frame(msg))
    assert out == [msg]
    assert d.stats.framing_errors >= 1


# ------------------------------------------------------------------ CAN: more inputs
OUR_IDS = [m.frame_id for m in load_dbc().messages]
DBC_LENGTH = {m.frame_id: m.length for m in load_dbc().messages}


def _signal_mask(codec: CanCodec, arb_id: int, payload: bytes) -> int:
    mask = 0
    for _name, start, length, _signed, _m in codec._layouts_by_id[arb_id].fields_of(payload):
        mask |= ((1 << length) - 1) << start
    return mask


@FUZZ
@given(st.sampled_from(OUR_IDS), st.data())
def test_every_can_id_with_a_random_payload_of_its_length(arb_id, data):
    codec = CanCodec(3)
    payload = data.draw(st.binary(min_size=DBC_LENGTH[arb_id], max_size=DBC_LENGTH[arb_id]))
    frame = CanFrame(arb_id, payload)
    dec = CanDecoder(codec)
    try:
        base, sig = codec.decode_frame(frame)
    except ProtocolError:
        assert dec.feed(frame) == [] and dec.stats.errors == 1
        return
    single = codec.decode_single(frame)
    if single is not None:  # a whole message: it re-encodes to the bits the frame carried
        (again,) = codec.encode(single)
        mask = _signal_mask(codec, arb_id, payload)
        raw = int.from_bytes(payload, "little") & mask
        assert int.from_bytes(again.data, "little") == raw
        assert dec.feed(frame) == [single]
    else:  # one segment's frame: the same signals, re-encoded, give the same bits
        assert codec._frame(base, sig).data == bytes(
            (int.from_bytes(payload, "little") & _signal_mask(codec, arb_id, payload)).to_bytes(
                len(payload), "little"
            )
        )
        assert dec.feed(frame) == []  # a group of three needs all three


@FUZZ
@given(st.sampled_from(OUR_IDS), st.data())
def test_can_frames_of_a_wrong_length_are_always_rejected(arb_id, data):
    n = data.draw(st.integers(0, 8).filter(lambda k: k != DBC_LENGTH[arb_id]))
    frame = CanFrame(arb_id, data.draw(st.binary(min_size=n, max_size=n)))
    dec = CanDecoder(CanCodec(3))
    with pytest.raises(ProtocolError):
        CanCodec(3).decode_frame(frame)
    assert dec.feed(frame) == []
    assert dec.stats.errors == 1


@FUZZ
@given(st.lists(messages, min_size=1, max_size=6), st.data())
def test_can_stream_with_truncated_and_mutated_frames_counts_everything(msgs, data):
    codec = CanCodec(3)
    dec = CanDecoder(codec)
    frames = [f for m in msgs for f in codec.encode(m)]
    fed = 0
    for f in frames:
        payload = bytearray(f.data)
        op = data.draw(st.sampled_from(["keep", "truncate", "mutate", "extend"]))
        if op == "truncate":
            payload = payload[: data.draw(st.integers(0, len(payload) - 1))]
        elif op == "mutate":
            payload[data.draw(st.integers(0, len(payload) - 1))] ^= data.draw(st.integers(1, 255))
        elif op == "extend" and len(payload) < 8:
            payload.append(data.draw(st.integers(0, 255)))
        dec.feed(CanFrame(f.arbitration_id, bytes(payload)))
        fed += 1
    s = dec.stats
    assert s.frames == fed
    assert s.errors + s.foreign <= fed


def _lose(frames, lost):
    return [f for i, f in enumerate(frames) if i not in lost]


# A2 and B0 lost: B1 and B2 restarted the group, and C0 completed it (fixed: in order only)
MIXED = (
    [ActuatorSetpoints((k,) * 9) for k in (1, 2, 3)],
    {2, 3},
)
# A1, A2 and B0 lost: A0 B1 B2 is in order, and no key tells A from B
MIXED_IN_ORDER = (
    [ActuatorSetpoints((k,) * 9) for k in (1, 2, 3)],
    {1, 2, 3},
)


def _three_in_a_row(msgs, lost: set[int]) -> bool:
    """Whether three consecutive frames of one message type (one CAN id) were lost."""
    for kind in {type(m) for m in msgs}:
        mine = [3 * i + k for i, m in enumerate(msgs) if type(m) is kind for k in range(3)]
        gone = [f in lost for f in mine]
        if any(all(gone[j : j + 3]) for j in range(len(gone) - 2)):
            return True
    return False


keyless = st.lists(
    st.builds(ActuatorSetpoints, positions) | st.builds(ActuatorFeedback, positions),
    min_size=2,
    max_size=5,
)


@FUZZ
@example(*MIXED)
@given(keyless, st.sets(st.integers(0, 14), max_size=6))
def test_can_frame_losses_never_make_a_message_that_was_not_sent(msgs, lost):
    """Frames lost on the bus (a receive FIFO overrun, a destroyed frame in the simulation):
    whatever the decoder still assembles is one of the messages that were sent, unless
    three frames of one id were lost in a row (next test)."""
    assume(not _three_in_a_row(msgs, lost))
    codec = CanCodec(3)
    dec = CanDecoder(codec)
    frames = [f for m in msgs for f in codec.encode(m)]
    out = [m for f in _lose(frames, lost) for m in dec.feed(f)]
    for m in out:
        assert m in msgs
    # every message none of whose frames was lost still arrives
    whole = [m for i, m in enumerate(msgs) if not {3 * i, 3 * i + 1, 3 * i + 2} & lost]
    assert [m for m in out if m in whole] == whole


@pytest.mark.xfail(
    strict=True,
    reason="ACT_SETPOINT / ACT_FEEDBACK / ACT_STATUS frames carry no message counter: when "
    "the last two frames of one message and the first of the next are lost, the rest "
    "completes a group in order (the DBC has no spare bits; needs CAN FD or a commit frame)",
)
def test_three_frames_lost_in_a_row_across_two_keyless_messages():
    msgs, lost = MIXED_IN_ORDER
    codec = CanCodec(3)
    dec = CanDecoder(codec)
    frames = [f for m in msgs for f in codec.encode(m)]
    out = [m for f in _lose(frames, lost) for m in dec.feed(f)]
    assert all(m in msgs for m in out)


@st.composite
def sample_runs(draw):
    """Consecutive samples, as the board sends them (seq + 1 each, wrapping)."""
    seq0 = draw(st.integers(0, 65535))
    n = draw(st.integers(0, 5))
    return [LoadCellSample((seq0 + i) % 65536, draw(counts), draw(status)) for i in range(n)]


@FUZZ
@given(sample_runs(), st.sets(st.integers(0, 14), max_size=6))
def test_can_frame_losses_never_make_a_sample_that_was_not_sent(msgs, lost):
    """Samples carry their seq in every frame: a group is never completed across samples."""
    codec = CanCodec(3)
    dec = CanDecoder(codec)
    frames = [f for m in msgs for f in codec.encode(m)]
    out = [m for f in _lose(frames, lost) for m in dec.feed(f)]
    for m in out:
        assert m in msgs
    # and a sample with any of its frames lost is never emitted
    complete = [m for i, m in enumerate(msgs) if not {3 * i, 3 * i + 1, 3 * i + 2} & lost]
    assert out == complete
