"""The master link's datagram format (docs/teleop.md): fixed header, payload, HMAC-SHA256 tag.

Every datagram, in both directions, is::

    header  32 bytes  magic "CWT1", version u8, type u8, payload length u16,
                      session id u64, sequence u64, send time i64 (ns, sender's CLOCK_REALTIME)
    payload 60 bytes  COMMAND (master -> robot) or FEEDBACK (robot -> master)
    tag     32 bytes  HMAC-SHA256(key, header + payload)

All integers and floats are little-endian; floats are IEEE 754 binary64. A receiver checks
the length and the four constant header fields (magic, version, type, payload length),
then the tag with a constant-time compare, and only then reads any other field
(:func:`open_datagram`). Nothing here reads a clock or a socket: the link (``teleop.link``)
and the client pass times in.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import operator
import os
import stat
import struct
from dataclasses import dataclass
from pathlib import Path

from continuum_wrench.errors import AuthenticationError, KeyFileError, ProtocolError

__all__ = [
    "DATAGRAM_SIZE",
    "KEY_FILE_MODE",
    "KEY_MIN_BYTES",
    "Buttons",
    "Command",
    "Feedback",
    "Mode",
    "MsgType",
    "encode_command",
    "encode_feedback",
    "load_key",
    "open_datagram",
    "write_key",
]

MAGIC = b"CWT1"
VERSION = 1
HEADER = struct.Struct("<4sBBHQQq")  # magic, version, type, payload length, session, seq, t
COMMAND_PAYLOAD = struct.Struct("<BBH7d")  # mode, buttons, reserved, 7 values
FEEDBACK_PAYLOAD = struct.Struct("<QBBH6d")  # ack seq, state, flags, reserved, wrench
TAG_SIZE = 32
PAYLOAD_SIZE = 60
DATAGRAM_SIZE = HEADER.size + PAYLOAD_SIZE + TAG_SIZE  # 124 bytes
KEY_MIN_BYTES = 32
KEY_FILE_MODE = 0o600  # the only mode a key file may have (docs/teleop.md)
assert COMMAND_PAYLOAD.size == PAYLOAD_SIZE == FEEDBACK_PAYLOAD.size
#: header + FEEDBACK payload in one pack (the same bytes as HEADER then FEEDBACK_PAYLOAD)
_FEEDBACK_BODY = struct.Struct("<4sBBHQQq" + FEEDBACK_PAYLOAD.format[1:])
_COMMAND_BODY = struct.Struct("<4sBBHQQq" + COMMAND_PAYLOAD.format[1:])
assert _FEEDBACK_BODY.size == _COMMAND_BODY.size == HEADER.size + PAYLOAD_SIZE


class MsgType(enum.IntEnum):
    COMMAND = 1  # master -> robot
    FEEDBACK = 2  # robot -> master


class Mode(enum.IntEnum):
    POSE = 0  # values = master position x, y, z (m) and orientation quaternion w, x, y, z
    TWIST = 1  # values = linear velocity (m/s), angular velocity (rad/s), 0


class Buttons(enum.IntFlag):
    DEADMAN = 1  # the operator's hand is on the master: motion may follow
    CLUTCH = 2  # pressed: master decoupled (reposition the hand); released: coupled again


_DEADMAN, _CLUTCH = int(Buttons.DEADMAN), int(Buttons.CLUTCH)


@dataclass(frozen=True, slots=True)
class Command:
    """An authenticated master command (SI, master frame)."""

    session: int
    seq: int
    send_ns: int  # sender's CLOCK_REALTIME
    mode: int
    buttons: int
    values: tuple[float, float, float, float, float, float, float]

    @property
    def deadman(self) -> bool:
        return bool(self.buttons & _DEADMAN)  # an int, not the IntFlag: once per cycle

    @property
    def clutch(self) -> bool:
        return bool(self.buttons & _CLUTCH)


@dataclass(frozen=True, slots=True)
class Feedback:
    """An authenticated feedback message (robot -> master, base frame mapped to master)."""

    session: int
    seq: int
    send_ns: int
    ack_seq: int  # the newest command sequence the robot accepted
    state: int  # teleop state (teleop.safety.State value)
    flags: int  # bit 0 estimate valid, bit 1 coupled (motion follows), bit 2 fault latched
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]


FLAG_VALID = 1
FLAG_COUPLED = 2
FLAG_FAULT = 4


#: HMAC-SHA256 keyed once per key (the key's pads hashed once): a copy per datagram costs
#: a third of ``hmac.new``; the tags are the same bytes
_KEYED: dict[bytes, hmac.HMAC] = {}


def _tag(key: bytes, body: bytes) -> bytes:
    if type(key) is not bytes:
        key = bytes(key)
    keyed = _KEYED.get(key)
    if keyed is None:
        if len(_KEYED) >= 16:  # a process holds a key or two; never grow without bound
            _KEYED.clear()
        keyed = _KEYED[key] = hmac.new(key, digestmod=hashlib.sha256)
    h = keyed.copy()
    h.update(body)
    return h.digest()


def _seal(key: bytes, body: bytes) -> bytes:
    return body + _tag(key, body)


def encode_command(
    key: bytes,
    session: int,
    seq: int,
    send_ns: int,
    mode: int,
    buttons: int,
    values: tuple[float, ...] | list[float],
) -> bytes:
    """One COMMAND datagram (``values``: 7 floats, see :class:`Mode`)."""
    if len(values) != 7:
        raise ProtocolError(f"a command carries 7 values, got {len(values)}")
    _fields(session=session, seq=seq, send_ns=send_ns, mode=mode, buttons=buttons)
    header = HEADER.pack(MAGIC, VERSION, MsgType.COMMAND, PAYLOAD_SIZE, session, seq, send_ns)
    payload = COMMAND_PAYLOAD.pack(int(mode), int(buttons), 0, *map(float, values))
    return _seal(key, header + payload)


_RANGES = {
    "session": (0, 2**64 - 1),
    "seq": (0, 2**64 - 1),
    "ack_seq": (0, 2**64 - 1),
    "send_ns": (-(2**63), 2**63 - 1),
    "mode": (0, 255),
    "buttons": (0, 255),
    "state": (0, 255),
    "flags": (0, 255),
}


_U64, _I63 = 2**64 - 1, 2**63
_FEEDBACK = int(MsgType.FEEDBACK)
#: the four constant header fields (magic, version, type, payload length) of each type
_PREFIX = {t: HEADER.pack(MAGIC, VERSION, t, PAYLOAD_SIZE, 0, 0, 0)[:8] for t in MsgType}


def _fields(**fields: int) -> None:
    """ProtocolError naming an integer field that does not fit its slot of the datagram."""
    if all(type(v) is int for v in fields.values()) and all(
        _RANGES[k][0] <= v <= _RANGES[k][1] for k, v in fields.items()
    ):
        return  # the common case, plain ints in range (operator.index below for the rest)
    for name, value in fields.items():
        lo, hi = _RANGES[name]
        try:
            ok = lo <= operator.index(value) <= hi
        except TypeError:
            ok = False
        if not ok:
            raise ProtocolError(f"datagram field {name} = {value!r}: not an integer in {lo}..{hi}")


def encode_feedback(
    key: bytes,
    session: int,
    seq: int,
    send_ns: int,
    ack_seq: int,
    state: int,
    flags: int,
    wrench: tuple[float, ...] | list[float],
) -> bytes:
    """One FEEDBACK datagram (``wrench``: force N then torque N m, master frame)."""
    if len(wrench) != 6:
        raise ProtocolError(f"a feedback message carries 6 values, got {len(wrench)}")
    if not (  # the robot sends one a cycle: plain ints in range pass here, the rest below
        type(session) is int
        and type(seq) is int
        and type(send_ns) is int
        and type(ack_seq) is int
        and type(state) is int
        and type(flags) is int
        and 0 <= session <= _U64
        and 0 <= seq <= _U64
        and 0 <= ack_seq <= _U64
        and -_I63 <= send_ns < _I63
        and 0 <= state <= 255
        and 0 <= flags <= 255
    ):
        _fields(
            session=session, seq=seq, send_ns=send_ns, ack_seq=ack_seq, state=state, flags=flags
        )
    body = _FEEDBACK_BODY.pack(
        MAGIC, VERSION, _FEEDBACK, PAYLOAD_SIZE, session, seq, send_ns,
        ack_seq, state, flags, 0, *map(float, wrench),
    )  # fmt: skip
    return body + _tag(key, body)


def open_datagram(key: bytes, data: bytes, expect: MsgType) -> Command | Feedback:
    """Check length, fixed header fields and the tag (constant time); then decode.

    Raises ProtocolError (malformed: wrong size, magic, version, type or length field) or
    AuthenticationError (the tag does not verify). No other field is read before the tag
    has been verified.
    """
    if len(data) != DATAGRAM_SIZE:
        raise ProtocolError(f"datagram of {len(data)} bytes, expected {DATAGRAM_SIZE}")
    if (
        data[:8] != _PREFIX.get(expect)
        and (  # the four constant fields at once, else each
            data[0:4] != MAGIC
            or data[4] != VERSION
            or data[5] != expect
            or data[6:8] != PAYLOAD_SIZE.to_bytes(2, "little")
        )
    ):
        raise ProtocolError(_header_fault(bytes(data[:8]), expect))
    body = data[:-TAG_SIZE]
    tag = _tag(key, body)
    if not hmac.compare_digest(tag, data[-TAG_SIZE:]):
        raise AuthenticationError("datagram tag does not verify")
    if expect is MsgType.COMMAND:
        _, _, _, _, session, seq, send_ns, mode, buttons, reserved, *vals = (
            _COMMAND_BODY.unpack_from(body, 0)
        )
        if reserved:  # authentic but not ours to read: a newer or broken master
            raise ProtocolError(f"command reserved field is 0x{reserved:04x}, must be 0")
        return Command(session, seq, send_ns, mode, buttons, tuple(vals))  # type: ignore[arg-type]
    _, _, _, _, session, seq, send_ns, ack, state, flags, _, *w = _FEEDBACK_BODY.unpack_from(
        body, 0
    )
    return Feedback(session, seq, send_ns, ack, state, flags, tuple(w[:3]), tuple(w[3:]))  # type: ignore[arg-type]


def _header_fault(head: bytes, expect: MsgType) -> str:
    """Which constant header field is wrong (these fields may be read before the tag)."""
    wrong = []
    if head[0:4] != MAGIC:
        wrong.append(f"magic {head[0:4]!r} (expected {MAGIC!r})")
    if head[4] != VERSION:
        wrong.append(f"version {head[4]} (expected {VERSION})")
    if head[5] != expect:
        wrong.append(f"type {head[5]} (expected {int(expect)}, {expect.name})")
    length = int.from_bytes(head[6:8], "little")
    if length != PAYLOAD_SIZE:
        wrong.append(f"payload length {length} (expected {PAYLOAD_SIZE})")
    return "datagram header: wrong " + ", ".join(wrong)


def load_key(path: str | Path) -> bytes:
    """The pre-shared key: hex text (at least 64 hex digits = 32 bytes) in a regular file of
    mode 600 exactly (owner read and write, nobody else; docs/teleop.md). Any other mode,
    0400 included, is a KeyFileError whose one line names the file, its mode and the fix."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise KeyFileError(f"key file {p}: {exc.strerror or exc}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise KeyFileError(f"key file {p} is not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode != KEY_FILE_MODE:
        why = " (other users may read or write it)" if mode & 0o077 else ""
        raise KeyFileError(
            f"key file {p} has mode {mode:04o}{why}; only {KEY_FILE_MODE:04o} is allowed, "
            f"fix it with: chmod 600 {p}"
        )
    try:
        text = p.read_text(encoding="ascii").strip()
        key = bytes.fromhex(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise KeyFileError(
            f"key file {p} must hold the key as hex digits (e.g. from: openssl rand -hex 32)"
        ) from exc
    if len(key) < KEY_MIN_BYTES:
        raise KeyFileError(
            f"key file {p} holds a {len(key)}-byte key; at least {KEY_MIN_BYTES} bytes "
            f"({2 * KEY_MIN_BYTES} hex digits) are required"
        )
    return key


def write_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Create a key file (mode 600) with ``key`` or 32 fresh random bytes; returns the key."""
    key = os.urandom(KEY_MIN_BYTES) if key is None else key
    if len(key) < KEY_MIN_BYTES:
        raise KeyFileError(f"a key needs at least {KEY_MIN_BYTES} bytes, got {len(key)}")
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(key.hex() + "\n")
        os.chmod(p, 0o600)
    except OSError as exc:
        raise KeyFileError(f"cannot write key file {p}: {exc}") from exc
    return key


def finite(values: tuple[float, ...]) -> bool:
    """All values finite (a helper for command validation)."""
    return all(math.isfinite(v) for v in values)
