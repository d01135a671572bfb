"""Serial wire transcripts, COBS and CRC-16 against independent references."""

from __future__ import annotations

import pytest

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
from continuum_wrench.actuation.serial_codec import (
    SerialCodec,
    SerialDeframer,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    decode_frame,
    encode_frame,
)
from continuum_wrench.errors import ChecksumError, FramingError, ProtocolError, ShapeError

# Documented in docs/protocol.md ("Transcripts").
TRANSCRIPTS = [
    (
        LoadCellSample(513, (0, 1, 2, 2048, 4095, 100, 200, 300, 400), (1, 0, 0, 0, 2, 0, 0, 0, 3)),
        "06011e0102090102010202010508ff0f6402c8062c019001010101020201010403cedd00",
    ),
    (
        ActuatorSetpoints((0, 1, -1, 1000, -1000, 524287, -524288, 12345, -12345)),
        "040225090101010201010107ffffffffe803010818fcffffffff07010105f8ff39300107c7cffffff6ac00",
    ),
    (
        ActuatorFeedback((5,) * 9),
        "05032509050101020501010205010102050101020501010205010102050101020501010205010103716b00",
    ),
    (
        ActuatorStatus((0, 1, 2) * 3, (0, 0, 1, 0, 0, 3, 0, 0, 2)),
        "040413090301020301020301020102010102030104028fd500",
    ),
    (DeviceCommand(Command.ENABLE), "06100101acef00"),
    (DeviceCommand(Command.FAULT_RESET), "061001038cad00"),
    (HostHeartbeat(42), "0620012afc4300"),
    (DeviceHeartbeat(7, DeviceState.FAULT, FaultCode.HOST_HEARTBEAT_LOST), "082103070202eb8500"),
    (DeviceFault(FaultCode.FOLLOWING_ERROR, 4), "0730020104b5fc00"),
    # type 0x31, 10 bytes: board id u32 LE, 100000 counts/kN u32 LE, 2048 u16 LE, then CRC
    (DeviceInfo(0x51A00001, 100.0, 2048), "04310a0106a051a086010104089eda00"),
    (SimClock(0x01020304), "0940040403020108e400"),
]


def crc16_bitwise(data: bytes) -> int:
    """Reference CRC-16/CCITT-FALSE, bit by bit."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    for data in (b"", b"\x00", b"\xff" * 40, bytes(range(256))):
        assert crc16_ccitt_false(data) == crc16_bitwise(data)


@pytest.mark.parametrize(
    ("raw", "enc"),
    [
        (b"", b"\x01"),
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    ],
)
def test_cobs_reference_vectors(raw, enc):
    # Vectors from the COBS paper / Wikipedia examples.
    assert cobs_encode(raw) == enc
    assert cobs_decode(enc) == raw


def test_cobs_long_runs():
    for n in (253, 254, 255, 508, 600):
        data = bytes((i % 255) + 1 for i in range(n))
        enc = cobs_encode(data)
        assert 0 not in enc
        assert cobs_decode(enc) == data


@pytest.mark.parametrize(("msg", "wire"), TRANSCRIPTS, ids=lambda x: type(x).__name__)
def test_encode_gives_documented_bytes(msg, wire):
    assert encode_frame(msg).hex() == wire


@pytest.mark.parametrize(("msg", "wire"), TRANSCRIPTS, ids=lambda x: type(x).__name__)
def test_documented_bytes_decode_to_values(msg, wire):
    raw = bytes.fromhex(wire)
    assert decode_frame(raw[:-1]) == msg
    body = cobs_decode(raw[:-1])
    assert crc16_bitwise(body[:-2]) == int.from_bytes(body[-2:], "big")
    assert body[1] == len(body) - 4


def test_stream_with_damage_resynchronises_and_counts():
    frames = [encode_frame(m) for m, _ in TRANSCRIPTS]
    bad_crc = bytearray(frames[0])
    bad_crc[5] ^= 0x01  # one bit: CRC-16 detects every single-bit error
    stream = b"\x55\x66" + b"".join([frames[1], bytes(bad_crc), frames[2], b"\x01\x00", frames[3]])
    d = SerialDeframer()  # joins mid-stream: garbage before the first 0x00 is discarded
    out = []
    for i in range(0, len(stream), 7):  # arbitrary chunking
        out += d.feed(stream[i : i + 7])
    assert out == [TRANSCRIPTS[2][0], TRANSCRIPTS[3][0]]
    assert d.stats.discarded_bytes == len(b"\x55\x66") + len(frames[1]) - 1
    assert d.stats.checksum_errors == 1
    assert d.stats.framing_errors == 1  # b"\x01" decodes to an empty, too short frame


def test_synced_decoder_takes_first_frame():
    d = SerialDeframer(synced=True)
    assert d.feed(encode_frame(HostHeartbeat(1))) == [HostHeartbeat(1)]


def test_overlong_garbage_is_dropped_and_resyncs():
    d = SerialDeframer(synced=True)
    assert d.feed(b"\x07" * 1000) == []
    assert d.stats.framing_errors == 1
    assert d.feed(b"\x00" + encode_frame(HostHeartbeat(2))) == [HostHeartbeat(2)]


def test_typed_errors():
    with pytest.raises(FramingError):
        decode_frame(b"")
    with pytest.raises(FramingError):
        decode_frame(b"\x05\x01")
    good = encode_frame(HostHeartbeat(3))[:-1]
    body = bytearray(cobs_decode(good))
    body[2] ^= 0xFF
    with pytest.raises(ChecksumError):
        decode_frame(cobs_encode(bytes(body)))
    # valid CRC, unknown type
    b = bytes([0x7E, 1, 0])
    with pytest.raises(ProtocolError):
        decode_frame(cobs_encode(b + crc16_ccitt_false(b).to_bytes(2, "big")))
    # valid CRC, count out of range (4096) in a sample
    b = bytes([0x01, 30, 0, 0, 9]) + (4096).to_bytes(2, "little") * 9 + bytes(9)
    with pytest.raises(ProtocolError):
        decode_frame(cobs_encode(b + crc16_ccitt_false(b).to_bytes(2, "big")))


def test_codec_checks_segment_count():
    with pytest.raises(ShapeError):
        SerialCodec(2).encode(ActuatorFeedback((0,) * 9))
    assert SerialCodec(3).encode(HostHeartbeat(0)) == encode_frame(HostHeartbeat(0))


def test_a_port_that_takes_no_data_waits_in_the_loop_then_is_a_lost_link():
    """A board that stops reading fills the port: the write waits in the event loop (the
    other tasks run meanwhile; the sample reads are among them), and after the write
    timeout the link is lost with a line that says for how long (``SerialBackend._send``,
    the link layer's contract with ``Backend``)."""
    import asyncio
    import os
    import tty

    from continuum_wrench.actuation.messages import HostHeartbeat
    from continuum_wrench.actuation.serial_backend import WRITE_TIMEOUT_S, SerialBackend
    from continuum_wrench.errors import DisconnectedError

    master, slave = os.openpty()
    tty.setraw(master)  # nobody reads the master: the board is gone quiet

    async def main() -> tuple[int, int]:
        b = SerialBackend(os.ttyname(slave), baud=1_000_000)
        await b._open_link()
        ticks, sent, stop = 0, 0, False

        async def other_task() -> None:
            nonlocal ticks
            while not stop:
                ticks += 1
                await asyncio.sleep(0)

        task = asyncio.create_task(other_task())
        await asyncio.sleep(0)
        before = ticks
        try:
            with pytest.raises(DisconnectedError, match=f"took no data for {WRITE_TIMEOUT_S:g} s"):
                for i in range(1_000_000):
                    await b._send(HostHeartbeat(i % 256))
                    sent += 1
        finally:
            stop = True
            await task
            await b._close_link()
        return ticks - before, sent

    try:
        ticks, sent = asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
    assert sent > 100  # the port's buffer took these first
    assert ticks > 100  # the loop ran other work while the write waited


def _stalled_port():
    """A pty whose master nobody reads until the test does (a board gone quiet)."""
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    os.set_blocking(master, False)
    return master, slave


def _drain(master: int) -> bytes:
    import os

    out = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


def test_a_frame_cut_short_does_not_take_the_next_one_with_it():
    """A send cancelled while part of its frame is on the wire (a move aborted while the
    port was full): the next frame, a DISABLE, still decodes whole on the board's side,
    because a delimiter goes before it."""
    import asyncio
    import os

    from continuum_wrench.actuation.messages import Command, DeviceCommand, HostHeartbeat
    from continuum_wrench.actuation.serial_backend import SerialBackend
    from continuum_wrench.actuation.serial_codec import SerialDeframer

    master, slave = _stalled_port()

    async def main() -> bytes:
        b = SerialBackend(os.ttyname(slave), baud=1_000_000)
        await b._open_link()
        wire = b""
        try:
            i = 0
            while True:  # fill the port until a write has to wait
                task = asyncio.create_task(b._send(HostHeartbeat(i % 256)))
                i += 1
                await asyncio.sleep(0)
                if not task.done():
                    break
                task.result()
            task.cancel()  # ... and abort it, part of its frame written
            with pytest.raises(asyncio.CancelledError):
                await task
            wire += _drain(master)
            await b._send(DeviceCommand(Command.DISABLE))
            wire += _drain(master)
        finally:
            await b._close_link()
        return wire

    try:
        wire = asyncio.run(main())
    finally:
        os.close(master)
        os.close(slave)
    board = SerialDeframer()
    msgs = board.feed(wire)
    assert msgs and msgs[-1] == DeviceCommand(Command.DISABLE)


def test_closing_the_port_ends_a_write_that_waits():
    """The link closed while a write waits for the port: the write ends at once with a
    lost link (``DisconnectedError``), not at its timeout, and later sends say so too."""
    import asyncio
    import os

    from continuum_wrench.actuation.messages import HostHeartbeat
    from continuum_wrench.actuation.serial_backend import SerialBackend
    from continuum_wrench.errors import DisconnectedError

    master, slave = _stalled_port()

    async def main() -> tuple[str, str]:
        b = SerialBackend(os.ttyname(slave), baud=1_000_000)
        await b._open_link()
        b._write_timeout_s = 3600.0  # only the close can end the wait
        i = 0
        while True:
            task = asyncio.create_task(b._send(HostHeartbeat(i % 256)))
            i += 1
            await asyncio.sleep(0)
            if not task.done():
                break
        queued = asyncio.create_task(b._send(HostHeartbeat(0)))  # behind it, on the lock
        await asyncio.sleep(0)
        await b._close_link()
        with pytest.raises(DisconnectedError) as waiting:
            await task
        with pytest.raises(DisconnectedError) as behind:
            await queued
        return str(waiting.value), str(behind.value)

    try:
        waiting, behind = asyncio.run(asyncio.wait_for(main(), 60))
    finally:
        os.close(master)
        os.close(slave)
    assert "closed while a write waited" in waiting
    assert "closed" in behind
