"""Hand-written little-endian CDR decoders (replay topics) and encoders (per-sample topics).

Replay reads the raw load cells, the backbone state, the configuration and the wrenches at
many times real time; mcap_ros2's generic decoder builds objects per field and is the
bottleneck. These decoders return the field values of the topic's record directly, and the
topic classes (:mod:`continuum_wrench.logging.topics`) use them only when the file's message
definition is byte-for-byte this package's (tests check they agree with the generic
decoder). Any inconsistency raises (struct.error, ValueError), which the reader turns into
a LogFormatError.

The encoders turn the message dict a topic class builds (``check_record``) into the bytes
mcap_ros2's generic encoder writes for it (XCDR1 little-endian: header ``00 01 00 00``,
alignment relative to byte 4, strings as uint32 length including the NUL, sequences as a
uint32 count then the elements aligned to their size, no trailing padding). Each is one
precompiled ``struct.Struct``; the parts that repeat (frame_id, joint names) are cached.
Each topic class names the one written for its message definition (``cdr_encode``), and
the tests check they are byte-for-byte the generic encoder's output.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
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


#: raw bytes and list of the name sequences seen last (one per JointState topic)
_last_names: list[tuple[bytes, list[str]]] = []


def joint_state(data: bytes) -> tuple[list[str], list[float], list[float], list[float]]:
    pos = _skip_header(data)
    start = _align(pos, 4)
    for raw, cached in _last_names:
        if data.startswith(raw, start):  # names seen before
            names, pos = list(cached), start + len(raw)
            break
    else:
        names, pos = _strings(data, pos)
        if len(_last_names) >= 4:
            del _last_names[0]
        _last_names.append((bytes(data[start:pos]), list(names)))
    position, pos = _array(data, pos, "d", 8)
    velocity, pos = _array(data, pos, "d", 8)
    effort, pos = _array(data, pos, "d", 8)
    return names, position, velocity, effort


def backbone_state(data: bytes) -> tuple[list[str], list[float], list[float]]:
    """JointState bytes -> (name, position, effort)."""
    names, position, _, effort = joint_state(data)
    return names, position, effort


def configuration(data: bytes) -> tuple[list[str], list[float]]:
    """JointState bytes -> (name, position)."""
    names, position, _, _ = joint_state(data)
    return names, position


def loadcell_raw(data: bytes) -> tuple[int, list[int], list[int]]:
    """LoadCellRaw bytes -> (seq, counts, status)."""
    pos = _align(_skip_header(data), 4)
    (seq,) = _U32.unpack_from(data, pos)
    counts, pos = _array(data, pos + 4, "H", 2)
    status, pos = _array(data, pos, "B", 1)
    return seq, counts, status


_WRENCH = struct.Struct("<6d")


def wrench_stamped(data: bytes) -> tuple[list[float], list[float]]:
    """WrenchStamped bytes -> (force, torque)."""
    pos = _align(_skip_header(data), 8)
    if pos + 48 > len(data):
        raise ValueError("wrench overruns the message")
    w = _WRENCH.unpack_from(data, pos)
    return list(w[:3]), list(w[3:])


# --- encoders: message dict (as built by topics.check_record) -> CDR bytes ----------------


def _pad(rel: int, k: int) -> int:
    return -rel % k


def _string_fmt(rel: int, value: str) -> tuple[str, list[Any], int]:
    """Format, arguments and new offset for one CDR string starting at ``rel``."""
    data = value.encode("utf-8")
    pad = _pad(rel, 4)
    rel += pad + 4 + len(data) + 1
    return f"{pad}xI{len(data) + 1}s", [len(data) + 1, data + b"\0"], rel


def _frame_prefix(frame_id: str) -> tuple[bytes, int]:
    """Bytes of Header.frame_id (it starts at rel 8, after the stamp) and the offset after."""
    fmt, args, rel = _string_fmt(8, frame_id)
    return struct.pack("<" + fmt, *args), rel


_FRAMES: dict[str, tuple[bytes, int]] = {}


def _frame(frame_id: str) -> tuple[bytes, int]:
    hit = _FRAMES.get(frame_id)
    if hit is None:
        if len(_FRAMES) > 64:
            _FRAMES.clear()
        hit = _FRAMES[frame_id] = _frame_prefix(frame_id)
    return hit


_STAMPED_CACHE: dict[tuple[str, bytes, int], struct.Struct] = {}


def _stamped_struct(key: str, frame: tuple[bytes, int], body: Callable[[int], str]) -> Any:
    """Struct for CDR header + stamp + frame_id + ``body(rel after frame_id)``."""
    ck = (key, frame[0], frame[1])
    st = _STAMPED_CACHE.get(ck)
    if st is None:
        if len(_STAMPED_CACHE) > 256:
            _STAMPED_CACHE.clear()
        st = _STAMPED_CACHE[ck] = struct.Struct(f"<4siI{len(frame[0])}s" + body(frame[1]))
    return st


def _wrench_body(rel: int) -> str:
    return f"{_pad(rel, 8)}x6d"


def _quality_body(rel: int) -> str:
    return f"?{_pad(rel + 1, 8)}x4d"


_WRENCH_PACK: dict[str, tuple[Any, bytes]] = {}


def pack_wrench_stamped(
    sec: int, nanosec: int, frame_id: str, f: Sequence[float], t: Sequence[float]
) -> bytes:
    """WrenchStamped bytes of a stamp, a frame and force / torque (3 floats each)."""
    hit = _WRENCH_PACK.get(frame_id)
    if hit is None:
        frame = _frame(frame_id)
        if len(_WRENCH_PACK) > 64:
            _WRENCH_PACK.clear()
        hit = _WRENCH_PACK[frame_id] = (_stamped_struct("wrench", frame, _wrench_body), frame[0])
    return hit[0].pack(_CDR_LE, sec, nanosec, hit[1], f[0], f[1], f[2], t[0], t[1], t[2])


def _can_frame_body(rel: int) -> str:
    return f"{_pad(rel, 4)}xI???B8s"


def pack_can_frame(
    sec: int,
    nanosec: int,
    frame_id: str,
    ident: int,
    is_rtr: bool,
    is_extended: bool,
    is_error: bool,
    dlc: int,
    data8: bytes,
) -> bytes:
    """can_msgs/msg/Frame bytes (``data8``: the eight data bytes, zero-padded)."""
    frame = _frame(frame_id)
    return _stamped_struct("can", frame, _can_frame_body).pack(
        _CDR_LE, sec, nanosec, frame[0], ident, is_rtr, is_extended, is_error, dlc, data8
    )


def pack_tf_message(
    sec: int,
    nanosec: int,
    transforms: Sequence[tuple[str, str, Sequence[float], Sequence[float]]],
) -> bytes:
    """tf2_msgs/TFMessage bytes: (parent, child, translation (3), rotation x y z w (4))
    each, all with one stamp (offsets relative to byte 4, as XCDR1 aligns them)."""
    out = bytearray(_CDR_LE)
    out += _U32.pack(len(transforms))
    for parent, child, t, q in transforms:
        rel = len(out) - 4
        out += b"\0" * _pad(rel, 4)
        out += struct.pack("<iI", sec, nanosec)
        for text in (parent, child):
            data = text.encode("utf-8")
            out += b"\0" * _pad(len(out) - 4, 4)
            out += _U32.pack(len(data) + 1) + data + b"\0"
        out += b"\0" * _pad(len(out) - 4, 8)
        out += _SEVEN_DOUBLES.pack(t[0], t[1], t[2], q[0], q[1], q[2], q[3])
    return bytes(out)


_SEVEN_DOUBLES = struct.Struct("<7d")


def _head(msg: dict[str, Any]) -> tuple[int, int, str]:
    """(sec, nanosec, frame_id) of a stamped message dict."""
    h = msg["header"]
    st = h["stamp"]
    return st["sec"], st["nanosec"], h["frame_id"]


def encode_wrench_stamped(msg: dict[str, Any]) -> bytes:
    w = msg["wrench"]
    f, t = w["force"], w["torque"]
    return pack_wrench_stamped(*_head(msg), (f["x"], f["y"], f["z"]), (t["x"], t["y"], t["z"]))


def pack_estimate_quality(
    sec: int,
    nanosec: int,
    frame_id: str,
    valid: bool,
    condition: float,
    force_bound_n: float,
    moment_bound_nm: float,
    chi: float,
) -> bytes:
    """EstimateQuality bytes of a stamp, a frame and the quality's values."""
    hit = _QUALITY_PACK.get(frame_id)
    if hit is None:
        frame = _frame(frame_id)
        if len(_QUALITY_PACK) > 64:
            _QUALITY_PACK.clear()
        hit = _QUALITY_PACK[frame_id] = (
            _stamped_struct("quality", frame, _quality_body),
            frame[0],
        )
    return hit[0].pack(
        _CDR_LE, sec, nanosec, hit[1], valid, condition, force_bound_n, moment_bound_nm, chi
    )


_QUALITY_PACK: dict[str, tuple[Any, bytes]] = {}


def encode_estimate_quality(msg: dict[str, Any]) -> bytes:
    return pack_estimate_quality(
        *_head(msg),
        bool(msg["valid"]),
        msg["condition"],
        msg["force_bound_n"],
        msg["moment_bound_nm"],
        msg["chi"],
    )


_TIMING = struct.Struct("<4sqqI")


def pack_cycle_timing(arrival_ns: int, published_ns: int, seq: int) -> bytes:
    """CycleTiming bytes."""
    return _TIMING.pack(_CDR_LE, arrival_ns, published_ns, seq)


def encode_cycle_timing(msg: dict[str, Any]) -> bytes:
    return _TIMING.pack(_CDR_LE, msg["arrival_ns"], msg["published_ns"], msg["seq"])


def _seq_fmt(rel: int, n: int, code: str, size: int) -> tuple[str, int]:
    """Format of a primitive sequence (count, then n elements) starting at ``rel``."""
    pad = _pad(rel, 4)
    rel += pad + 4
    fmt = f"{pad}xI"
    if n:
        epad = _pad(rel, size) if size > 1 else 0
        fmt += f"{epad}x{n}{code}"
        rel += epad + n * size
    return fmt, rel


_JS_CACHE: dict[tuple[str, tuple[str, ...], int, int, int], tuple[struct.Struct, bytes]] = {}


def _joint_state_struct(
    frame_id: str, names: tuple[str, ...], npos: int, nvel: int, neff: int
) -> tuple[struct.Struct, bytes]:
    """Struct for a JointState of these sizes, and the constant frame_id + names bytes."""
    fmt, args, rel = _string_fmt(8, frame_id)
    pad = _pad(rel, 4)
    fmt += f"{pad}xI"
    rel += pad + 4
    for name in names:
        f, a, rel = _string_fmt(rel, name)
        fmt += f
        args += a
    const = struct.pack("<" + fmt, *args[:2], len(names), *args[2:])
    tail = ""
    for n in (npos, nvel, neff):
        f, rel = _seq_fmt(rel, n, "d", 8)
        tail += f
    if len(_JS_CACHE) > 256:
        _JS_CACHE.clear()
    hit = _JS_CACHE[(frame_id, names, npos, nvel, neff)] = (
        struct.Struct(f"<4siI{len(const)}s{tail}"),
        const,
    )
    return hit


def pack_joint_state(
    sec: int,
    nanosec: int,
    frame_id: str,
    names: Sequence[str],
    pos: Sequence[float],
    vel: Sequence[float],
    eff: Sequence[float],
) -> bytes:
    """JointState bytes of a stamp, a frame, the names and their values."""
    key = (frame_id, tuple(names), len(pos), len(vel), len(eff))
    hit = _JS_CACHE.get(key)
    if hit is None:
        hit = _joint_state_struct(*key)
    return hit[0].pack(
        _CDR_LE, sec, nanosec, hit[1], len(pos), *pos, len(vel), *vel, len(eff), *eff
    )


def encode_joint_state(msg: dict[str, Any]) -> bytes:
    return pack_joint_state(
        *_head(msg), msg["name"], msg["position"], msg["velocity"], msg["effort"]
    )


_LC_CACHE: dict[tuple[str, int, int], struct.Struct] = {}


def pack_loadcell_raw(
    sec: int,
    nanosec: int,
    frame_id: str,
    seq: int,
    counts: Sequence[int],
    status: Sequence[int],
) -> bytes:
    """LoadCellRaw bytes of a stamp, a frame, the sequence number, counts and status."""
    frame = _frame(frame_id)
    key = (frame_id, len(counts), len(status))
    s = _LC_CACHE.get(key)
    if s is None:
        rel = frame[1]
        pad = _pad(rel, 4)
        fmt = f"<4siI{len(frame[0])}s{pad}xI"
        rel += pad + 4
        f, rel = _seq_fmt(rel, len(counts), "H", 2)
        fmt += f
        f, rel = _seq_fmt(rel, len(status), "B", 1)
        fmt += f
        if len(_LC_CACHE) > 256:
            _LC_CACHE.clear()
        s = _LC_CACHE[key] = struct.Struct(fmt)
    return s.pack(_CDR_LE, sec, nanosec, frame[0], seq, len(counts), *counts, len(status), *status)


def encode_loadcell_raw(msg: dict[str, Any]) -> bytes:
    return pack_loadcell_raw(*_head(msg), msg["seq"], msg["counts"], msg["status"])


def _pose_body(rel: int) -> str:
    return f"{_pad(rel, 8)}x7d"


def pack_pose_stamped(
    sec: int, nanosec: int, frame_id: str, p: Sequence[float], q_xyzw: Sequence[float]
) -> bytes:
    """PoseStamped bytes of a stamp, a frame, a position and a quaternion (x y z w)."""
    frame = _frame(frame_id)
    return _stamped_struct("pose", frame, _pose_body).pack(
        _CDR_LE, sec, nanosec, frame[0], p[0], p[1], p[2], *q_xyzw[:4]
    )


def pack_teleop_status(
    sec: int, nanosec: int, frame_id: str, head: Sequence[Any], counters: Sequence[int]
) -> bytes:
    """TeleopStatus bytes: (state, coupled, deadman, session, command_seq, command_age_ns)
    and the uint64 counters after them."""
    frame = _frame(frame_id)
    n = len(counters)

    def body(rel: int) -> str:
        return f"B??{_pad(rel + 3, 8)}xQQq{n}Q"

    return _stamped_struct(f"teleop{n}", frame, body).pack(
        _CDR_LE, sec, nanosec, frame[0], *head, *counters
    )


def _cdr_string(rel: int, value: str) -> tuple[bytes, int]:
    """Padding, length and NUL-terminated bytes of a CDR string at ``rel``; the new rel."""
    data = value.encode("utf-8")
    pad = _pad(rel, 4)
    return b"\0" * pad + _U32.pack(len(data) + 1) + data + b"\0", rel + pad + 4 + len(data) + 1


_LOG_HEAD = struct.Struct("<4siIB")


def pack_log(
    sec: int,
    nanosec: int,
    level: int,
    name: str,
    msg: str,
    file: str = "",
    function: str = "",
    line: int = 0,
) -> bytes:
    """rcl_interfaces/msg/Log bytes."""
    parts = [_LOG_HEAD.pack(_CDR_LE, sec, nanosec, level)]
    rel = 9
    for text in (name, msg, file, function):
        b, rel = _cdr_string(rel, text)
        parts.append(b)
    parts.append(b"\0" * _pad(rel, 4) + _U32.pack(line))
    return b"".join(parts)


# --- layouts: where a message's values sit, for decoding many messages at once ----------
#
# ``*_layout(data)`` walks one message exactly as its decoder above does (raising where it
# raises) and returns its value regions: ``(key, offset, dtype, count)``, ``key`` the
# record's field (None: a region whose values are not returned, e.g. JointState.velocity).
# Every other byte but the stamp (bytes 4..12) is layout: a message with the same length
# and the same layout bytes has its values at the same offsets (logging.columns).

Region = tuple[str | None, int, str, int]


def _array_region(data: bytes, pos: int, size: int) -> tuple[int, int, int]:
    """(count, first element, end) of a primitive sequence at ``pos`` (as ``_array``)."""
    pos = _align(pos, 4)
    (count,) = _U32.unpack_from(data, pos)
    pos += 4
    if count:
        pos = _align(pos, size)
    end = pos + count * size
    if end > len(data):
        raise ValueError("array overruns the message")
    return count, pos, end


def loadcell_raw_layout(data: bytes) -> list[Region]:
    """LoadCellRaw: seq, counts, status."""
    pos = _align(_skip_header(data), 4)
    if pos + 4 > len(data):
        raise ValueError("seq overruns the message")
    n, c0, end = _array_region(data, pos + 4, 2)
    k, s0, _ = _array_region(data, end, 1)
    return [("seq", pos, "<u4", 1), ("counts", c0, "<u2", n), ("status", s0, "u1", k)]


def joint_state_layout(data: bytes) -> list[Region]:
    """JointState: position, velocity, effort (the names are layout)."""
    _, pos = _strings(data, _skip_header(data))
    out: list[Region] = []
    for key in ("position", "velocity", "effort"):
        n, start, pos = _array_region(data, pos, 8)
        out.append((key, start, "<f8", n))
    return out


def wrench_stamped_layout(data: bytes) -> list[Region]:
    """WrenchStamped: force, torque."""
    pos = _align(_skip_header(data), 8)
    if pos + 48 > len(data):
        raise ValueError("wrench overruns the message")
    return [("force", pos, "<f8", 3), ("torque", pos + 24, "<f8", 3)]


def estimate_quality_layout(data: bytes) -> list[Region]:
    """EstimateQuality: valid, condition, force_bound_n, moment_bound_nm, chi."""
    pos = _skip_header(data)
    if pos + 1 > len(data):
        raise ValueError("valid overruns the message")
    start = _align(pos + 1, 8)
    if start + 32 > len(data):
        raise ValueError("quality overruns the message")
    return [
        ("valid", pos, "?", 1),
        ("condition", start, "<f8", 1),
        ("force_bound_n", start + 8, "<f8", 1),
        ("moment_bound_nm", start + 16, "<f8", 1),
        ("chi", start + 24, "<f8", 1),
    ]


_FOUR_DOUBLES = struct.Struct("<4d")


def estimate_quality(data: bytes) -> tuple[bool, float, float, float, float]:
    """EstimateQuality bytes -> (valid, condition, force_bound_n, moment_bound_nm, chi)."""
    regions = estimate_quality_layout(data)
    byte = data[regions[0][1]]
    if byte > 1:
        raise ValueError(f"bool byte {byte}")
    return (bool(byte), *_FOUR_DOUBLES.unpack_from(data, regions[1][1]))


def _string(data: bytes, pos: int) -> tuple[str, int]:
    pos = _align(pos, 4)
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if n == 0 or pos + n > len(data):
        raise ValueError("string overruns the message")
    return data[pos : pos + n - 1].decode(), pos + n


_STAMP = struct.Struct("<iI")


def tf_message(
    data: bytes,
) -> tuple[tuple[tuple[str, str, list[float], list[float]], ...]]:
    """TFMessage bytes -> ((parent, child, translation, rotation x y z w) per transform,);
    the transforms' own stamps are not kept (a TF record has its message's)."""
    if data[:4] != _CDR_LE:
        raise ValueError("not little-endian CDR")
    (count,) = _U32.unpack_from(data, 4)
    if count > len(data):
        raise ValueError("transform sequence longer than the message")
    pos = 8
    out = []
    for _ in range(count):
        pos = _align(pos, 4) + _STAMP.size
        parent, pos = _string(data, pos)
        child, pos = _string(data, pos)
        pos = _align(pos, 8)
        v = _SEVEN_DOUBLES.unpack_from(data, pos)
        pos += 56
        out.append((parent, child, list(v[:3]), list(v[3:])))
    return (tuple(out),)
