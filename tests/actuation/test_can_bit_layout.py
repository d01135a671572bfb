"""The codec's integer packing gives cantools' own bytes and signals for every DBC message."""

from __future__ import annotations

import cantools.database
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.can_codec import BitLayout, CanCodec, load_dbc
from continuum_wrench.errors import ProtocolError

MESSAGES = load_dbc().messages


def test_every_message_of_the_dbc_takes_the_integer_path():
    # if a message ever needs cantools (scaled, big-endian...), the fallback must be tested
    assert all(BitLayout.supports(m) for m in MESSAGES)
    codec = CanCodec(3)
    assert set(codec._layouts) == {m.frame_id for m in MESSAGES}


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_decode_matches_cantools_on_any_payload(message, data):
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length))
    expected = message.decode(payload, decode_choices=False, scaling=False)
    assert BitLayout(message).decode(payload) == expected


def _field_value(sg, valid: bool):
    if sg.is_signed:
        lo, hi = -(1 << (sg.length - 1)), (1 << (sg.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sg.length) - 1
    if valid:
        return st.integers(lo, hi)
    return st.one_of(st.integers(hi + 1, hi + (1 << 30)), st.integers(lo - (1 << 30), lo - 1))


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_encode_matches_cantools_bytes_and_overflow(message, data):
    # a multiplexed message (segment M) carries its plain signals and one segment's
    mux = [sg for sg in message.signals if sg.is_multiplexer]
    chosen = data.draw(st.integers(0, 15)) if mux else None
    present = [
        sg for sg in message.signals if sg.multiplexer_ids is None or chosen in sg.multiplexer_ids
    ]
    signals = {sg.name: data.draw(_field_value(sg, True)) for sg in present}
    if mux:
        signals[mux[0].name] = chosen
    expected = message.encode(signals, scaling=False, strict=False, padding=False)
    assert BitLayout(message).encode(signals) == bytes(expected)
    assert BitLayout(message).decode(bytes(expected)) == signals
    bad = data.draw(st.sampled_from(present))
    signals[bad.name] = data.draw(_field_value(bad, False))
    with pytest.raises(OverflowError):
        message.encode(signals, scaling=False, strict=False, padding=False)
    with pytest.raises(OverflowError):
        BitLayout(message).encode(signals)


def test_per_segment_messages_are_multiplexed_by_segment_with_channel_names():
    # the frame of segment s carries channels 3s..3s+2 at the bits segment 0's carry
    for message in MESSAGES:
        if not message.is_multiplexed():
            continue
        layout = BitLayout(message)
        assert layout.mux == ("segment", 0, 0xF)
        assert sorted(layout.by_mux) == list(range(16))
        base = [(start, length, signed) for _n, start, length, signed, _m in layout.by_mux[0]]
        for s in range(16):
            f = layout.by_mux[s]
            assert [(start, length, signed) for _n, start, length, signed, _m in f] == base
            names = [n for n, *_ in f if n not in ("segment", "seq")]
            assert {int(n.rsplit("_", 1)[1]) // 3 for n in names} == {s}


def test_the_fallback_still_goes_through_cantools():
    codec = CanCodec(3)
    codec._layouts.clear()
    codec._layouts_by_id.clear()
    fast = CanCodec(3)
    from continuum_wrench.actuation.messages import LoadCellSample

    msg = LoadCellSample(123, tuple(range(100, 109)), (0,) * 8 + (2,))
    assert [f.data for f in codec.encode(msg)] == [f.data for f in fast.encode(msg)]
    for f in fast.encode(msg):
        assert codec.decode_frame(f) == fast.decode_frame(f)
    from continuum_wrench.actuation.can_codec import CanDecoder
    from continuum_wrench.actuation.messages import ActuatorStatus

    status = ActuatorStatus((0, 1, 2) * 3, (0, 0, 1, 0, 0, 3, 0, 0, 4))
    slow = CanDecoder(codec)
    assert [m for f in codec.encode(status) for m in slow.feed(f)] == [status]
    assert [f.data for f in codec.encode(status)] == [f.data for f in fast.encode(status)]
    assert isinstance(load_dbc(), cantools.database.can.Database)


SPARSE_MUX_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 M: 2 A
 SG_ sel M : 0|4@1+ (1,0) [0|15] "" B
 SG_ x_0 m0 : 4|8@1+ (1,0) [0|255] "" B
 SG_ x_1 m1 : 4|8@1- (1,0) [-128|127] "" B
 SG_ tail : 12|4@1+ (1,0) [0|15] "" B
"""


def test_a_multiplexer_value_the_dbc_does_not_define():
    (message,) = cantools.database.load_string(SPARSE_MUX_DBC, database_format="dbc").messages
    layout = BitLayout(message)
    assert BitLayout.supports(message) and sorted(layout.by_mux) == [0, 1]
    for data in (bytes([0x10, 0x30]), bytes([0xF1, 0x3F])):  # sel 0 (x_0 = 1), sel 1 (x_1 = -1)
        assert layout.decode(data) == message.decode(data, decode_choices=False, scaling=False)
    with pytest.raises(cantools.database.DecodeError):
        message.decode(bytes([0x02, 0]), decode_choices=False, scaling=False)
    with pytest.raises(ProtocolError, match="sel = 2 is not defined"):
        layout.decode(bytes([0x02, 0]))
    with pytest.raises(ProtocolError, match="sel = 2 is not defined"):
        layout.encode({"sel": 2, "tail": 0})
    with pytest.raises(OverflowError):
        layout.encode({"sel": 16, "tail": 0})
