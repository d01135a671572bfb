"""The codec's integer packing gives cantools' own bytes and signals for every DBC message."""

from __future__ import annotations

import cantools.database
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.can_codec import BitLayout, CanCodec, load_dbc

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
    signals = {sg.name: data.draw(_field_value(sg, True)) for sg in message.signals}
    expected = message.encode(signals, scaling=False, strict=False, padding=False)
    assert BitLayout(message).encode(signals) == bytes(expected)
    bad = data.draw(st.sampled_from(message.signals))
    signals[bad.name] = data.draw(_field_value(bad, False))
    with pytest.raises(OverflowError):
        message.encode(signals, scaling=False, strict=False, padding=False)
    with pytest.raises(OverflowError):
        BitLayout(message).encode(signals)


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
    assert isinstance(load_dbc(), cantools.database.can.Database)
