"""Serial framing: type + length + payload + CRC-16, COBS-encoded, 0x00-delimited.

One frame on the wire::

    COBS( type:u8 | length:u8 | payload[length] | crc16:u16 big-endian ) | 0x00

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0; check
value 0x29B1 for b"123456789") over type, length and payload. COBS removes every 0x00
from the frame, so 0x00 only ever marks a frame's end and the decoder resynchronises on
the next one after any damage. Payload layouts (little-endian) are in docs/protocol.md
and in the ``_encode_payload`` / ``_decode_payload`` pair below.

:class:`SerialDeframer` never raises on bad input: a damaged frame is dropped and
counted by kind (framing, checksum, protocol) and decoding resumes at the next delimiter.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

from continuum_wrench.actuation.messages import (
    CHANNELS_PER_SEGMENT,
    MAX_SEGMENTS,
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorStatus,
    DeviceCommand,
    DeviceFault,
    DeviceHeartbeat,
    DeviceInfo,
    HostHeartbeat,
    LoadCellSample,
    Message,
    SimClock,
)
from continuum_wrench.errors import (
    ChecksumError,
    FramingError,
    InputError,
    ProtocolError,
    ShapeError,
)

__all__ = [
    "MAX_FRAME_BYTES",
    "MessageType",
    "SerialCodec",
    "SerialDeframer",
    "cobs_decode",
    "cobs_encode",
    "crc16_ccitt_false",
    "decode_frame",
    "encode_frame",
]

DELIMITER = b"\x00"
#: Longest encoded frame (without delimiter) the decoder accepts before it resyncs.
MAX_FRAME_BYTES = 1 + 2 + 255 + 2 + 2


class MessageType:
    """The message-type byte of a serial frame."""

    LOAD_CELL_SAMPLE = 0x01
    ACTUATOR_SETPOINTS = 0x02
    ACTUATOR_FEEDBACK = 0x03
    ACTUATOR_STATUS = 0x04
    DEVICE_COMMAND = 0x10
    HOST_HEARTBEAT = 0x20
    DEVICE_HEARTBEAT = 0x21
    DEVICE_FAULT = 0x30
    DEVICE_INFO = 0x31
    SIM_CLOCK = 0x40


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (``binascii.crc_hqx`` with init 0xFFFF)."""
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without any 0x00 (delimiter not added)."""
    out = bytearray()
    for chunk in bytes(data).split(b"\x00"):
        # A zero-free chunk longer than 254 bytes is split into 0xFF-coded blocks.
        while len(chunk) >= 254:
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises FramingError on a malformed block."""
    out = bytearray()
    i, n = 0, len(data)
    if n == 0:
        raise FramingError("empty COBS frame")
    while i < n:
        code = data[i]
        if code == 0:
            raise FramingError(f"zero byte inside COBS frame at offset {i}")
        end = i + code
        if end > n:
            raise FramingError(f"COBS block at offset {i} runs past the frame end")
        block = data[i + 1 : end]
        if 0 in block:
            raise FramingError(f"zero byte inside COBS block at offset {i}")
        out += block
        i = end
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)


_U16 = struct.Struct("<H")
#: DEVICE_INFO payload: board id u32, counts per kilonewton u32, zero-load count u16
_INFO = struct.Struct("<IIH")


def _encode_payload(msg: Message) -> tuple[int, bytes]:
    if isinstance(msg, LoadCellSample):
        n = len(msg.counts)
        return MessageType.LOAD_CELL_SAMPLE, struct.pack(
            f"<HB{n}H{n}B", msg.seq, n, *msg.counts, *msg.status
        )
    if isinstance(msg, ActuatorSetpoints | ActuatorFeedback):
        n = len(msg.positions_counts)
        t = (
            MessageType.ACTUATOR_SETPOINTS
            if isinstance(msg, ActuatorSetpoints)
            else MessageType.ACTUATOR_FEEDBACK
        )
        return t, struct.pack(f"<B{n}i", n, *msg.positions_counts)
    if isinstance(msg, ActuatorStatus):
        n = len(msg.states)
        return MessageType.ACTUATOR_STATUS, struct.pack(
            f"<B{n}B{n}B", n, *(int(s) for s in msg.states), *(int(f) for f in msg.faults)
        )
    if isinstance(msg, DeviceCommand):
        return MessageType.DEVICE_COMMAND, struct.pack("<B", int(msg.command))
    if isinstance(msg, HostHeartbeat):
        return MessageType.HOST_HEARTBEAT, struct.pack("<B", msg.counter)
    if isinstance(msg, DeviceHeartbeat):
        return MessageType.DEVICE_HEARTBEAT, struct.pack(
            "<BBB", msg.counter, int(msg.state), int(msg.fault)
        )
    if isinstance(msg, DeviceFault):
        return MessageType.DEVICE_FAULT, struct.pack("<BB", int(msg.fault), msg.actuator)
    if isinstance(msg, DeviceInfo):
        return MessageType.DEVICE_INFO, _INFO.pack(
            msg.board_id, msg.counts_per_kn, msg.offset_counts
        )
    if isinstance(msg, SimClock):
        return MessageType.SIM_CLOCK, struct.pack("<I", msg.tick)
    raise TypeError(f"not a protocol message: {msg!r}")


def _channels(payload: bytes, per_channel: int, head: int) -> int:
    if len(payload) < head:
        raise ProtocolError("payload too short for its header")
    n = payload[head - 1]
    if n == 0 or n % CHANNELS_PER_SEGMENT or n > CHANNELS_PER_SEGMENT * MAX_SEGMENTS:
        raise ProtocolError(f"channel count {n} is not 3*n segments")
    if len(payload) != head + per_channel * n:
        raise ProtocolError(f"payload of {len(payload)} bytes for {n} channels")
    return n


def _decode_payload(mtype: int, payload: bytes) -> Message:
    try:
        if mtype == MessageType.LOAD_CELL_SAMPLE:
            n = _channels(payload, 3, 3)
            seq = _U16.unpack_from(payload)[0]
            counts = struct.unpack_from(f"<{n}H", payload, 3)
            status = tuple(payload[3 + 2 * n :])
            return LoadCellSample(seq, counts, status)
        if mtype in (MessageType.ACTUATOR_SETPOINTS, MessageType.ACTUATOR_FEEDBACK):
            n = _channels(payload, 4, 1)
            pos = struct.unpack_from(f"<{n}i", payload, 1)
            if mtype == MessageType.ACTUATOR_SETPOINTS:
                return ActuatorSetpoints(pos)
            return ActuatorFeedback(pos)
        if mtype == MessageType.ACTUATOR_STATUS:
            n = _channels(payload, 2, 1)
            return ActuatorStatus(tuple(payload[1 : 1 + n]), tuple(payload[1 + n :]))
        fixed = {
            MessageType.DEVICE_COMMAND: 1,
            MessageType.HOST_HEARTBEAT: 1,
            MessageType.DEVICE_HEARTBEAT: 3,
            MessageType.DEVICE_FAULT: 2,
            MessageType.DEVICE_INFO: _INFO.size,
            MessageType.SIM_CLOCK: 4,
        }
        if mtype not in fixed:
            raise ProtocolError(f"unknown message type {mtype:#04x}")
        if len(payload) != fixed[mtype]:
            raise ProtocolError(f"type {mtype:#04x}: {len(payload)} payload bytes")
        if mtype == MessageType.DEVICE_COMMAND:
            return DeviceCommand(payload[0])
        if mtype == MessageType.HOST_HEARTBEAT:
            return HostHeartbeat(payload[0])
        if mtype == MessageType.DEVICE_HEARTBEAT:
            return DeviceHeartbeat(payload[0], payload[1], payload[2])
        if mtype == MessageType.DEVICE_INFO:
            board_id, cpkn, offset = _INFO.unpack(payload)
            return DeviceInfo(board_id, cpkn / 1000.0, offset)
        if mtype == MessageType.SIM_CLOCK:
            return SimClock(struct.unpack("<I", payload)[0])
        return DeviceFault(payload[0], payload[1])
    except InputError as exc:
        # A value the message types reject (a count > 4095, an unknown enum ...).
        raise ProtocolError(f"type {mtype:#04x}: {exc}") from exc


def encode_frame(msg: Message) -> bytes:
    """The bytes on the wire for ``msg``, delimiter included."""
    mtype, payload = _encode_payload(msg)
    if len(payload) > 255:
        raise ShapeError(f"payload of {len(payload)} bytes exceeds the 255-byte frame limit")
    body = bytes((mtype, len(payload))) + payload
    crc = crc16_ccitt_false(body)
    return cobs_encode(body + crc.to_bytes(2, "big")) + DELIMITER


def decode_frame(encoded: bytes) -> Message:
    """Decode one COBS-encoded frame (without its delimiter).

    Raises FramingError (COBS or length damage), ChecksumError (CRC mismatch) or
    ProtocolError (unknown type, payload that does not fit the type); nothing else.
    """
    raw = cobs_decode(encoded)
    if len(raw) < 4:
        raise FramingError(f"frame of {len(raw)} bytes is shorter than header + CRC")
    body, crc = raw[:-2], int.from_bytes(raw[-2:], "big")
    if crc16_ccitt_false(body) != crc:
        raise ChecksumError(f"CRC {crc:#06x} != computed {crc16_ccitt_false(body):#06x}")
    if body[1] != len(body) - 2:
        raise FramingError(f"length byte {body[1]} but {len(body) - 2} payload bytes")
    return _decode_payload(body[0], body[2:])


@dataclass
class SerialDecoderStats:
    """What a :class:`SerialDeframer` has seen."""

    frames: int = 0  # delimited frames examined
    messages: int = 0
    framing_errors: int = 0
    checksum_errors: int = 0
    protocol_errors: int = 0
    discarded_bytes: int = 0  # bytes before the first delimiter (joining mid-stream)

    @property
    def errors(self) -> int:
        return self.framing_errors + self.checksum_errors + self.protocol_errors


class SerialDeframer:
    """Byte stream -> messages. Feed any chunking; damaged frames are dropped and counted.

    Until the first delimiter is seen the decoder is unsynchronised (it joined a stream
    mid-frame) and those bytes are discarded silently into ``stats.discarded_bytes``.
    """

    def __init__(self, *, synced: bool = False) -> None:
        self.stats = SerialDecoderStats()
        self.last_error: ProtocolError | None = None
        self._buf = bytearray()
        self._synced = synced

    def feed(self, data: bytes) -> list[Message]:
        """Messages completed by ``data``."""
        out: list[Message] = []
        buf = self._buf
        buf += data
        start = 0
        while True:
            end = buf.find(0, start)
            if end < 0:
                break
            frame = bytes(buf[start:end])
            start = end + 1
            if not self._synced:
                self._synced = True
                self.stats.discarded_bytes += len(frame)
                continue
            if not frame:
                continue  # idle delimiters are allowed between frames
            self.stats.frames += 1
            if len(frame) > MAX_FRAME_BYTES:
                self._error(FramingError(f"frame of {len(frame)} bytes is too long"))
                continue
            try:
                out.append(decode_frame(frame))
            except ProtocolError as exc:
                self._error(exc)
                continue
            self.stats.messages += 1
        del buf[:start]
        if len(buf) > MAX_FRAME_BYTES:
            # No delimiter for longer than any frame: drop and wait for the next one.
            self.stats.frames += 1
            self._error(FramingError(f"{len(buf)} bytes without a delimiter"))
            buf.clear()
            self._synced = False
        return out

    def _error(self, exc: ProtocolError) -> None:
        self.last_error = exc
        if isinstance(exc, ChecksumError):
            self.stats.checksum_errors += 1
        elif isinstance(exc, FramingError):
            self.stats.framing_errors += 1
        else:
            self.stats.protocol_errors += 1


class SerialCodec:
    """Encoder + deframer pair for a link with a known channel count."""

    def __init__(self, n_segments: int = 3) -> None:
        if not 1 <= n_segments <= MAX_SEGMENTS:
            raise ShapeError(f"n_segments = {n_segments} outside [1, {MAX_SEGMENTS}]")
        self.n_segments = n_segments

    def encode(self, msg: Message) -> bytes:
        """Wire bytes of ``msg``; a per-channel message must match the segment count."""
        n = getattr(msg, "n_segments", None)
        if n is not None and n != self.n_segments:
            raise ShapeError(f"message has {n} segments, the link is set up for {self.n_segments}")
        return encode_frame(msg)
