"""Hand-written little-endian CDR decoders for the replay topics' fixed schemas.

Replay reads ``/loadcell/raw``, ``/backbone/state`` and ``/robot/configuration`` at many
times real time; mcap_ros2's generic decoder builds objects per field and is the bottleneck.
These decoders return the topic's record directly and are used only when the file's
message definition is byte-for-byte this package's (tests check they agree with the generic
decoder). Any inconsistency raises (struct.error, ValueError), which the reader turns into
a LogFormatError.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

_U32 = struct.Struct("<I")
_CDR_LE = b"\x00\x01\x00\x00"


def _skip_header(data: bytes) -> int:
    """Position after std_msgs/Header (offsets are relative to byte 4)."""
    if data[:4] != _CDR_LE:
        raise ValueError("not little-endian CDR")
    # stamp: int32 sec, uint32 nanosec at rel 0..8; frame_id: uint32 length + bytes
    (n,) = _U32.unpack_from(data, 12)
    return 16 + n


def _align(pos: int, k: int) -> int:
    rel = pos - 4
    return pos + (-rel % k)


def _strings(data: bytes, pos: int) -> tuple[list[str], int]:
    pos = _align(pos, 4)
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    if count > len(data):
        raise ValueError("string sequence longer than the message")
    out = []
    for _ in range(count):
        pos = _align(pos, 4)
        (n,) = _U32.unpack_from(data, pos)
        pos += 4
        if n == 0 or pos + n > len(data):
            raise ValueError("string overruns the message")
        out.append(data[pos : pos + n - 1].decode())
        pos += n
    return out, pos


def _array(data: bytes, pos: int, code: str, size: int) -> tuple[list[Any], int]:
    pos = _align(pos, 4)
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    if count:
        pos = _align(pos, size)
    end = pos + count * size
    if end > len(data):
        raise ValueError("array overruns the message")
    return list(struct.unpack_from(f"<{count}{code}", data, pos)), end


def joint_state(data: bytes) -> tuple[list[str], list[float], list[float], list[float]]:
    pos = _skip_header(data)
    names, pos = _strings(data, pos)
    position, pos = _array(data, pos, "d", 8)
    velocity, pos = _array(data, pos, "d", 8)
    effort, pos = _array(data, pos, "d", 8)
    return names, position, velocity, effort


def backbone_state(data: bytes) -> dict[str, Any]:
    names, position, _, effort = joint_state(data)
    return {"name": names, "position": position, "effort": effort}


def configuration(data: bytes) -> dict[str, Any]:
    names, position, _, _ = joint_state(data)
    return {"name": names, "psi_rad": position}


def loadcell_raw(data: bytes) -> dict[str, Any]:
    pos = _align(_skip_header(data), 4)
    (seq,) = _U32.unpack_from(data, pos)
    counts, pos = _array(data, pos + 4, "H", 2)
    status, pos = _array(data, pos, "B", 1)
    return {"seq": seq, "counts": counts, "status": status}


#: topic -> decoder from CDR bytes to the record (valid for this package's msgdefs only).
FAST_DECODERS: dict[str, Callable[[bytes], dict[str, Any]]] = {
    "/backbone/state": backbone_state,
    "/robot/configuration": configuration,
    "/loadcell/raw": loadcell_raw,
}
