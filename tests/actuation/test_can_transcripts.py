"""CAN wire transcripts: given messages -> exactly the documented frames, and back."""

from __future__ import annotations

import cantools
import pytest

from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame, load_dbc
from continuum_wrench.actuation.messages import (
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorStatus,
    Command,
    DeviceCommand,
    DeviceFault,
    DeviceHeartbeat,
    DeviceInfo,
    DeviceState,
    FaultCode,
    HostHeartbeat,
    LoadCellSample,
    SimClock,
)
from continuum_wrench.errors import ProtocolError, ShapeError

# The transcripts documented in docs/protocol.md ("Transcripts").
TRANSCRIPTS = [
    (
        LoadCellSample(513, (0, 1, 2, 2048, 4095, 100, 200, 300, 400), (1, 0, 0, 0, 2, 0, 0, 0, 3)),
        [(0x100, "1004080040000800"), (0x100, "81040800e0ff9301"), (0x100, "02070820034b4006")],
    ),
    (
        ActuatorSetpoints((0, 1, -1, 1000, -1000, 524287, -524288, 12345, -12345)),
        [(0x200, "0000000100f0ffff"), (0x200, "813e0018fcffff7f"), (0x200, "020080393070fcfc")],
    ),
    (
        ActuatorFeedback((5,) * 9),
        [(0x280, "5000000500500000"), (0x280, "5100000500500000"), (0x280, "5200000500500000")],
    ),
    (
        ActuatorStatus((0, 1, 2) * 3, (0, 0, 1, 0, 0, 3, 0, 0, 2)),
        [(0x300, "0021000001"), (0x300, "0121000003"), (0x300, "0221000002")],
    ),
    (DeviceCommand(Command.ENABLE), [(0x0A0, "01")]),
    (DeviceCommand(Command.DISABLE), [(0x0A0, "02")]),
    (DeviceCommand(Command.FAULT_RESET), [(0x0A0, "03")]),
    (HostHeartbeat(42), [(0x700, "2a")]),
    (DeviceHeartbeat(7, DeviceState.FAULT, FaultCode.HOST_HEARTBEAT_LOST), [(0x701, "070202")]),
    (DeviceFault(FaultCode.FOLLOWING_ERROR, 4), [(0x080, "0104")]),
    # board id 0x51A00001 LE; 100 counts/N = 100000 counts/kN = 0x186A0 at bit 32; 2048 at 52
    (DeviceInfo(0x51A00001, 100.0, 2048), [(0x702, "0100a051a0860180")]),
    (SimClock(0x01020304), [(0x703, "04030201")]),
]


@pytest.mark.parametrize(("msg", "frames"), TRANSCRIPTS, ids=lambda x: type(x).__name__)
def test_encode_gives_documented_frames(msg, frames):
    got = [(f.arbitration_id, f.data.hex()) for f in CanCodec(3).encode(msg)]
    assert got == frames


@pytest.mark.parametrize(("msg", "frames"), TRANSCRIPTS, ids=lambda x: type(x).__name__)
def test_documented_frames_decode_to_values(msg, frames):
    dec = CanDecoder(CanCodec(3))
    out = [m for i, d in frames for m in dec.feed(CanFrame(i, bytes.fromhex(d)))]
    assert out == [msg]
    assert dec.stats.errors == 0


def test_lc_sample_bit_layout_by_hand():
    # segment 0: status_0 = 1 -> bits 4..5; seq 513 = 0x201 from bit 10; counts_1 = 1 at bit 38.
    data = bytes.fromhex("1004080040000800")
    bits = int.from_bytes(data, "little")
    assert bits & 0xF == 0
    assert (bits >> 4) & 0x3 == 1
    assert (bits >> 10) & 0xFFFF == 513
    assert (bits >> 26) & 0xFFF == 0
    assert (bits >> 38) & 0xFFF == 1
    assert (bits >> 50) & 0xFFF == 2


def test_dbc_ships_in_package_and_parses():
    db = load_dbc()
    names = {m.name for m in db.messages}
    assert names == {
        "DEVICE_FAULT",
        "HOST_COMMAND",
        "LC_SAMPLE",
        "ACT_SETPOINT",
        "ACT_FEEDBACK",
        "ACT_STATUS",
        "HOST_HEARTBEAT",
        "DEVICE_HEARTBEAT",
        "DEVICE_INFO",
        "SIM_CLOCK",
    }
    assert isinstance(db, cantools.database.can.Database)


def test_id_offset_and_segment_count():
    codec = CanCodec(2, id_offset=0x10)
    frames = codec.encode(HostHeartbeat(1))
    assert frames[0].arbitration_id == 0x710
    s = LoadCellSample(3, (1,) * 6, (0,) * 6)
    frames = codec.encode(s)
    assert [f.arbitration_id for f in frames] == [0x110, 0x110]
    dec = CanDecoder(codec)
    assert [m for f in frames for m in dec.feed(f)] == [s]
    # frames of the un-offset board are someone else's
    assert CanDecoder(codec).feed(CanFrame(0x100, frames[0].data)) == []
    with pytest.raises(ShapeError):
        codec.encode(LoadCellSample(3, (1,) * 9, (0,) * 9))


def test_fd_mode_marks_frames():
    frames = CanCodec(3, fd=True).encode(HostHeartbeat(1))
    assert frames[0].is_fd


def test_segment_out_of_range_is_protocol_error():
    codec = CanCodec(1)
    frames = CanCodec(3).encode(ActuatorFeedback((0,) * 9))
    with pytest.raises(ProtocolError):
        codec.decode_frame(frames[2])
    dec = CanDecoder(codec)
    assert dec.feed(frames[2]) == []
    assert dec.stats.errors == 1


def test_wrong_length_is_protocol_error():
    codec = CanCodec(3)
    with pytest.raises(ProtocolError):
        codec.decode_frame(CanFrame(0x100, bytes(7)))
    with pytest.raises(ProtocolError):
        codec.decode_frame(CanFrame(0x701, bytes([1, 9, 0])))  # state 9 is not a state


def test_missing_segment_never_mixes_samples():
    codec = CanCodec(3)
    a = LoadCellSample(10, (100,) * 9, (0,) * 9)
    b = LoadCellSample(11, (200,) * 9, (0,) * 9)
    fa, fb = codec.encode(a), codec.encode(b)
    dec = CanDecoder(codec)
    out = [m for f in [fa[0], fa[1], fb[0], fb[1], fb[2]] for m in dec.feed(f)]
    assert out == [b]
    assert dec.stats.incomplete == 1


def test_foreign_frames_are_counted_not_errors():
    dec = CanDecoder(CanCodec(3))
    assert dec.feed(CanFrame(0x123, b"\x01\x02")) == []
    assert dec.stats.foreign == 1 and dec.stats.errors == 0


def test_out_of_range_values_are_rejected_before_the_wire():
    with pytest.raises(ValueError):
        ActuatorSetpoints((1 << 19,) + (0,) * 8)
    with pytest.raises(ShapeError):
        LoadCellSample(0, (0,) * 8, (0,) * 8)
