"""The datagram format, its authentication and the key file (docs/teleop.md)."""

from __future__ import annotations

import hashlib
import hmac
import os
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.errors import AuthenticationError, KeyFileError, ProtocolError
from continuum_wrench.teleop.protocol import (
    DATAGRAM_SIZE,
    Command,
    Feedback,
    MsgType,
    encode_command,
    encode_feedback,
    load_key,
    open_datagram,
    write_key,
)

KEY = bytes(range(32))


def test_command_round_trip_and_layout():
    d = encode_command(KEY, 0xAB, 7, 123456789, 0, 1, [1e-3, -2e-3, 0.5, 1.0, 0.0, 0.0, 0.0])
    assert len(d) == DATAGRAM_SIZE == 124
    # the documented layout: header, payload, tag = HMAC-SHA256 over header + payload
    assert d[:4] == b"CWT1" and d[4] == 1 and d[5] == MsgType.COMMAND
    assert struct.unpack_from("<HQQq", d, 6) == (60, 0xAB, 7, 123456789)
    assert d[-32:] == hmac.new(KEY, d[:-32], hashlib.sha256).digest()
    c = open_datagram(KEY, d, MsgType.COMMAND)
    assert isinstance(c, Command)
    assert (c.session, c.seq, c.send_ns, c.mode, c.deadman, c.clutch) == (
        0xAB,
        7,
        123456789,
        0,
        True,
        False,
    )
    assert c.values == (1e-3, -2e-3, 0.5, 1.0, 0.0, 0.0, 0.0)


def test_an_authentic_command_with_its_reserved_field_set_is_refused():
    d = encode_command(KEY, 0xAB, 7, 123456789, 0, 1, [0.0] * 3 + [1.0, 0, 0, 0])
    body = bytearray(d[:-32])
    struct.pack_into("<H", body, 34, 0x0102)  # after the 32-byte header, mode and buttons
    sealed = bytes(body) + hmac.new(KEY, bytes(body), hashlib.sha256).digest()
    with pytest.raises(ProtocolError, match="reserved field is 0x0102"):
        open_datagram(KEY, sealed, MsgType.COMMAND)


def test_feedback_round_trip():
    d = encode_feedback(KEY, 5, 9, 42, 8, 2, 3, [0.1, -0.2, 0.3, 1e-3, 0.0, -1e-3])
    fb = open_datagram(KEY, d, MsgType.FEEDBACK)
    assert isinstance(fb, Feedback)
    assert (fb.session, fb.seq, fb.ack_seq, fb.state, fb.flags) == (5, 9, 8, 2, 3)
    assert fb.force_n == (0.1, -0.2, 0.3) and fb.torque_nm == (1e-3, 0.0, -1e-3)


def test_feedback_bytes_follow_the_layout_table():
    """docs/teleop.md's table, packed by hand, tagged with hmac.new: the same 124 bytes."""
    import hashlib
    import hmac
    import struct

    wrench = [0.1, -0.2, 0.3, 1e-3, 0.0, -5e-324]
    body = (
        b"CWT1"
        + struct.pack("<BBH", 1, 2, 60)
        + struct.pack("<QQq", 2**64 - 1, 9, -(2**63))
        + struct.pack("<QBBH", 8, 4, 7, 0)
        + struct.pack("<6d", *wrench)
    )
    want = body + hmac.new(KEY, body, hashlib.sha256).digest()
    assert encode_feedback(KEY, 2**64 - 1, 9, -(2**63), 8, 4, 7, wrench) == want
    assert encode_feedback(bytearray(KEY), 2**64 - 1, 9, -(2**63), 8, 4, 7, wrench) == want
    for bad in ({"seq": 2**64}, {"state": 256}, {"flags": -1}, {"send_ns": 2**63}):
        args = {"session": 1, "seq": 1, "send_ns": 0, "ack_seq": 0, "state": 0, "flags": 0}
        args.update(bad)
        with pytest.raises(ProtocolError, match=next(iter(bad))):
            encode_feedback(KEY, wrench=wrench, **args)


def test_wrong_key_or_any_flipped_bit_fails_authentication():
    d = encode_command(KEY, 1, 1, 0, 0, 1, [0.0] * 3 + [1.0, 0, 0, 0])
    with pytest.raises(AuthenticationError):
        open_datagram(b"x" * 32, d, MsgType.COMMAND)
    for byte in (8, 20, 31, 40, 91, 100, 123):  # session, seq, time, payload, tag
        bad = bytearray(d)
        bad[byte] ^= 0x01
        with pytest.raises(AuthenticationError):
            open_datagram(KEY, bytes(bad), MsgType.COMMAND)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda d: d[:-1],
        lambda d: d + b"\0",
        lambda d: b"XWT1" + d[4:],
        lambda d: d[:4] + b"\x02" + d[5:],
        lambda d: d[:6] + b"\x3d\x00" + d[8:],
        lambda d: b"",
    ],
)
def test_malformed_datagrams_are_rejected_before_the_tag(mutate):
    d = encode_command(KEY, 1, 1, 0, 0, 1, [0.0] * 3 + [1.0, 0, 0, 0])
    with pytest.raises(ProtocolError) as info:
        open_datagram(KEY, mutate(d), MsgType.COMMAND)
    assert not isinstance(info.value, AuthenticationError)


def test_a_feedback_datagram_is_not_a_command():
    d = encode_feedback(KEY, 5, 9, 42, 8, 2, 3, [0.0] * 6)
    with pytest.raises(ProtocolError):
        open_datagram(KEY, d, MsgType.COMMAND)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=200))
def test_random_bytes_never_decode(data):
    with pytest.raises(ProtocolError):
        open_datagram(KEY, data, MsgType.COMMAND)


def test_key_file_rules(tmp_path):
    p = tmp_path / "teleop.key"
    key = write_key(p)
    assert (os.stat(p).st_mode & 0o777) == 0o600
    assert load_key(p) == key
    os.chmod(p, 0o644)
    with pytest.raises(KeyFileError, match=r"chmod 600 .*teleop\.key"):
        load_key(p)
    os.chmod(p, 0o640)
    with pytest.raises(KeyFileError, match="chmod 600"):
        load_key(p)
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    os.chmod(short, 0o600)
    with pytest.raises(KeyFileError, match="at least 32 bytes"):
        load_key(short)
    junk = tmp_path / "junk.key"
    junk.write_text("not hex at all\n")
    os.chmod(junk, 0o600)
    with pytest.raises(KeyFileError, match="hex"):
        load_key(junk)
    with pytest.raises(KeyFileError, match=r"missing\.key"):
        load_key(tmp_path / "missing.key")
