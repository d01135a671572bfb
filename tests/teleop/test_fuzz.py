"""Property tests and fuzzing of the master link (issue 14, "Reliability and security").

- Float edge cases in every value slot and every mode (+-1e308, +-max float, subnormals,
  -0.0, NaNs with different payload bits, +-inf, the neighbours of every SafetyConfig limit):
  no exception escapes, every datagram ends in exactly one counter, and a rejected command
  produces no setpoint change (the clock-free harness with ideal actuators).
- Limits at binary64 precision: a limit itself and the float just inside it are accepted,
  the float just past it (``math.nextafter``) is rejected, for the default and for any
  configured limit.
- Fuzzing: random bytes, mutated authentic datagrams (bit flips, byte writes, truncation,
  extension, insertion, deletion), the safety checks on arbitrary inputs, and random teleop
  TOML documents (structured from the schema, then mutated as text): nothing but the
  project's typed errors escapes, and a typed error names what is wrong.

Deterministic (``derandomize=True``) and without wall-clock assertions; the example counts
are in the ``settings`` of each test (4500 in all).
"""

from __future__ import annotations

import json
import math
import re
import struct
import sys
import tempfile
import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from continuum_wrench.errors import (
    AuthenticationError,
    ConfigError,
    ContinuumWrenchError,
    ProtocolError,
)
from continuum_wrench.teleop.config import (
    FeedbackConfig,
    LinkConfig,
    MotionConfig,
    SafetyConfig,
    TeleopConfig,
)
from continuum_wrench.teleop.link import LinkReceiver
from continuum_wrench.teleop.protocol import (
    DATAGRAM_SIZE,
    Command,
    Feedback,
    MsgType,
    encode_command,
    encode_feedback,
    open_datagram,
)
from continuum_wrench.teleop.safety import check_command, force_increasing, hard_limit_run

from .harness import Harness

KEY = bytes(range(32))
T0 = 1_700_000_000 * 10**9  # a CLOCK_REALTIME reading
ADDR = ("127.0.0.1", 40000)
S = SafetyConfig()
MAX = sys.float_info.max
TINY = 5e-324  # the smallest subnormal
INF = math.inf


def settings_(n: int) -> settings:
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


def nan_bits(mantissa: int, negative: bool = False) -> float:
    """A NaN with the given 52 mantissa bits (bit 51 set: quiet; clear: signalling)."""
    assert 0 < mantissa < 2**52
    return struct.unpack("<d", struct.pack("<Q", (negative << 63) | (0x7FF << 52) | mantissa))[0]


def bits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


NANS = [
    nan_bits(1 << 51),  # the default quiet NaN
    nan_bits(1 << 51, negative=True),
    nan_bits(1),  # signalling, lowest payload bit
    nan_bits(0xDEADBEEF),
    nan_bits(2**52 - 1, negative=True),
    nan_bits((1 << 51) | 0x5A5A5),
]


def limit_neighbours(limit: float) -> list[float]:
    """The limit, the float just inside (towards 0) and just past it, with both signs."""
    out = []
    for x in (limit, math.nextafter(limit, 0.0), math.nextafter(limit, INF)):
        out += [x, -x]
    return out


QUAT_LO, QUAT_HI = 1.0 - S.quaternion_tolerance, 1.0 + S.quaternion_tolerance
EDGES = [
    1e308,
    -1e308,
    MAX,
    -MAX,
    TINY,
    -TINY,
    sys.float_info.min,  # smallest normal
    -sys.float_info.min,
    0.0,
    -0.0,
    INF,
    -INF,
    *NANS,
    *limit_neighbours(S.max_master_position_m),
    *limit_neighbours(S.max_master_speed_m_s),
    *limit_neighbours(S.max_master_rate_rad_s),
    *limit_neighbours(QUAT_LO),
    *limit_neighbours(QUAT_HI),
]
edge = st.sampled_from(EDGES) | st.floats(allow_nan=True, allow_infinity=True)
modes = st.sampled_from([0, 1]) | st.integers(0, 255)
buttons_ = st.sampled_from([0, 1, 2, 3]) | st.integers(0, 255)

#: valid commands that move the robot (checked in test_the_base_commands_move_the_robot)
BASE = {
    0: [0.004, 0.004, 0.004, 1.0, 0.0, 0.0, 0.0],  # POSE: 4 mm of master travel
    1: [0.01, 0.01, 0.01, 0.1, 0.1, 0.1, 0.0],  # TWIST: 17 mm/s, 0.17 rad/s
}


@st.composite
def edge_commands(draw: st.DrawFn) -> tuple[int, int, list[float]]:
    """(mode, buttons, values): a valid base command with edge values in some slots."""
    mode = draw(modes)
    values = list(BASE.get(mode, BASE[0]))
    for slot in draw(st.sets(st.integers(0, 6), min_size=1, max_size=7)):
        values[slot] = draw(edge)
    return mode, draw(buttons_), values


def _norm_ok(values: list[float], limit: float) -> bool:
    return math.sqrt(math.fsum(v * v for v in values)) <= limit * (1 + 1e-15)


# --------------------------------------------------------------------- edge values


def test_nan_payloads_survive_the_datagram():
    """The NaNs under test really arrive with their payload bits."""
    d = encode_command(KEY, 1, 1, T0, 0, 1, NANS[:7] + [0.0] * (7 - len(NANS[:7])))
    cmd = open_datagram(KEY, d, MsgType.COMMAND)
    assert [bits(v) for v in cmd.values[:6]] == [bits(v) for v in NANS[:6]]
    assert len({bits(v) for v in NANS}) == len(NANS)


@pytest.mark.slow
@settings_(1000)
@given(edge_commands())
def test_check_command_is_total_and_accepts_only_commands_within_the_limits(c):
    mode, buttons, values = c
    why = check_command(Command(1, 1, T0, mode, buttons, tuple(values)), S)
    if why is not None:
        assert isinstance(why, str) and why
        if not all(math.isfinite(v) for v in values):
            assert why == "non-finite value"
        event("rejected")
        return
    event("accepted")
    assert all(math.isfinite(v) for v in values)
    assert mode in (0, 1) and buttons & ~3 == 0
    if mode == 0:
        assert _norm_ok(values[:3], S.max_master_position_m)
        qn = math.sqrt(math.fsum(v * v for v in values[3:]))
        assert QUAT_LO * (1 - 1e-15) <= qn <= QUAT_HI * (1 + 1e-15)
    else:
        assert _norm_ok(values[:3], S.max_master_speed_m_s)
        assert _norm_ok(values[3:6], S.max_master_rate_rad_s)
        assert values[6] == 0.0


def test_a_huge_signed_value_is_invalid_not_an_overflow():
    """The reported crash: a correctly signed command with 1e308 raised OverflowError."""
    r = LinkReceiver(KEY, LinkConfig(), S)
    assert r.receive(encode_command(KEY, 1, 1, T0, 0, 1, BASE[0]), ADDR, 0, T0) == "accepted"
    for seq, (mode, vals) in enumerate(
        [
            (0, [1e308, 0, 0, 1, 0, 0, 0]),
            (0, [1e308, 1e308, 1e308, 1, 0, 0, 0]),
            (0, [0, 0, 0, 1e308, 1e308, 0, 0]),
            (0, [0, 0, 0, 1e-200, 1e-200, 1e-200, 1e-200]),  # squares underflow to 0
            (1, [-MAX, MAX, 0, 0, 0, 0, 0]),
            (1, [0, 0, 0, 1e308, -1e308, 1e308, 0]),
            (1, [0, 0, 0, 0, 0, 0, 1e308]),
        ],
        start=2,
    ):
        d = encode_command(KEY, 1, seq, T0, mode, 1, vals)
        assert r.receive(d, ADDR, seq, T0) == "invalid"
    assert r.counts["invalid"] == 7 and r.latest.cmd.seq == 1
    reports = r.poll(10)
    assert [code for _l, code, _t in reports] == ["LINK_SESSION", "TELEOP_REFUSED_INVALID"]


def _counted_once(r: LinkReceiver, before: dict[str, int], verdict: str) -> None:
    grew = {k: r.counts[k] - before[k] for k in r.counts if r.counts[k] != before[k]}
    assert grew == {verdict: 1}, (verdict, grew)


@pytest.mark.slow
@settings_(300)
@given(st.lists(edge_commands(), min_size=1, max_size=20))
def test_every_edge_datagram_ends_in_exactly_one_counter(cmds):
    r = LinkReceiver(KEY, LinkConfig(), S)
    latest = None
    for seq, (mode, buttons, values) in enumerate(cmds, start=1):
        t = T0 + seq * 1_000_000
        d = encode_command(KEY, 7, seq, t, mode, buttons, values)
        before = dict(r.counts)
        verdict = r.receive(d, ADDR, seq, t)
        _counted_once(r, before, verdict)
        expect = check_command(Command(7, seq, t, mode, buttons, tuple(values)), S)
        assert verdict == ("accepted" if expect is None else "invalid")
        if verdict == "accepted":
            latest = r.latest
            assert latest.cmd.seq == seq
        else:
            assert r.latest is latest  # a rejected command never becomes the newest
    assert sum(r.counts.values()) == len(cmds)


@pytest.mark.slow
@settings_(250)
@given(st.lists(edge_commands(), min_size=1, max_size=3), st.integers(1, 30))
def test_a_rejected_edge_command_moves_nothing(cmds, cycles_after):
    h = Harness()
    h.engage()
    for _ in range(3):
        h.pose()
        h.cycle()
    q0, good, n0 = h.q.copy(), h.rx.latest, len(h.setpoints)
    for mode, buttons, values in cmds:
        h.seq += 1
        d = encode_command(KEY, h.session, h.seq, h.now, mode, buttons, values)
        before = dict(h.rx.counts)
        verdict = h.rx.receive(d, ("127.0.0.1", 50000), h.now, h.now)
        _counted_once(h.rx, before, verdict)
        if verdict == "accepted":
            event("an edge command was valid: motion allowed")
            return
        assert verdict == "invalid"
        h.cycle()
    h.run(cycles_after)
    event("all rejected")
    assert h.rx.latest is good
    assert np.array_equal(h.q, q0)
    assert all(np.array_equal(q, q0) for _t, q in h.setpoints[n0:])


def test_the_base_commands_move_the_robot():
    """The test above has teeth: its base commands, accepted, do move the tip."""
    for mode, values in BASE.items():
        h = Harness()
        h.engage()
        q0 = h.q.copy()
        for _ in range(10):
            assert h.command(values, mode=mode) == "accepted"
            h.cycle()
        assert np.abs(h.q - q0).max() > 1e-6, mode


# --------------------------------------------------------------------- limits


def _limit_cases(cfg: SafetyConfig):
    """(mode, slot, value, accepted) around every limit of ``cfg``: the limit and the
    float just inside pass, the float just past fails, in every slot it applies to."""
    tol = cfg.quaternion_tolerance
    lo, hi = 1.0 - tol, 1.0 + tol
    groups = [
        (0, range(3), cfg.max_master_position_m),
        (1, range(3), cfg.max_master_speed_m_s),
        (1, range(3, 6), cfg.max_master_rate_rad_s),
    ]
    for mode, slots, limit in groups:
        for slot in slots:
            for sign in (1.0, -1.0):
                yield mode, slot, sign * limit, True
                yield mode, slot, sign * math.nextafter(limit, 0.0), True
                yield mode, slot, sign * math.nextafter(limit, INF), False
    for slot in range(3, 7):  # the quaternion's norm in [1 - tol, 1 + tol]
        for sign in (1.0, -1.0):
            yield 0, slot, sign * hi, True
            yield 0, slot, sign * math.nextafter(hi, 0.0), True
            yield 0, slot, sign * math.nextafter(hi, INF), False
            yield 0, slot, sign * lo, True
            yield 0, slot, sign * math.nextafter(lo, INF), True
            yield 0, slot, sign * math.nextafter(lo, 0.0), False
    for v, ok in ((0.0, True), (-0.0, True), (TINY, False), (-TINY, False)):
        yield 1, 6, v, ok  # a twist's 7th value must be zero


def _one_slot(mode: int, slot: int, value: float) -> list[float]:
    values = [0.0] * 7
    if mode == 0 and slot < 3:
        values[3] = 1.0  # a unit quaternion beside a position
    values[slot] = value
    return values


def _check_limits(cfg: SafetyConfig) -> int:
    r = LinkReceiver(KEY, LinkConfig(), cfg)
    n = 0
    for seq, (mode, slot, value, ok) in enumerate(_limit_cases(cfg), start=1):
        d = encode_command(KEY, 3, seq, T0, mode, 1, _one_slot(mode, slot, value))
        before = dict(r.counts)
        verdict = r.receive(d, ADDR, seq, T0)
        assert verdict == ("accepted" if ok else "invalid"), (mode, slot, value.hex(), verdict)
        _counted_once(r, before, verdict)
        n += 1
    return n


def test_default_limits_are_inclusive_at_binary64_precision():
    assert _check_limits(S) == 3 * 3 * 2 * 3 + 4 * 2 * 6 + 4  # 106 datagrams


def _finite_in(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@settings_(150)
@given(
    _finite_in(1e-3, 100.0),
    _finite_in(1e-4, 100.0),
    _finite_in(1e-4, 1000.0),
    _finite_in(1e-6, 0.5),
)
def test_any_configured_limit_is_inclusive_at_binary64_precision(pos, speed, rate, tol):
    doc = {
        "safety": {
            "max_master_position_m": pos,
            "max_master_speed_m_s": speed,
            "max_master_rate_rad_s": rate,
            "quaternion_tolerance": tol,
        }
    }
    _check_limits(TeleopConfig.from_mapping(doc).safety)


# --------------------------------------------------------------------- fuzzing: datagrams


def _assert_names_the_fault(exc: ProtocolError, data: bytes, expect: MsgType) -> None:
    msg = str(exc)
    assert msg and "\n" not in msg
    if len(data) != DATAGRAM_SIZE:
        assert f"datagram of {len(data)} bytes, expected {DATAGRAM_SIZE}" == msg
        assert not isinstance(exc, AuthenticationError)
    elif isinstance(exc, AuthenticationError):
        assert "tag" in msg
        assert data[:4] == b"CWT1" and data[4] == 1 and data[5] == expect and data[6:8] == b"<\0"
    else:
        assert msg.startswith("datagram header: wrong ")
        named = [f for f in ("magic", "version", "type", "payload length") if f in msg]
        assert named
        assert ("magic" in named) == (data[:4] != b"CWT1")
        assert ("version" in named) == (data[4] != 1)
        assert ("type" in named) == (data[5] != expect)
        assert ("payload length" in named) == (data[6:8] != b"<\0")


header_like = st.builds(
    lambda h, rest: h + rest,
    st.sampled_from([b"CWT1\x01\x01<\x00", b"CWT1\x01\x02<\x00", b"CWT1\x02\x01<\x00"])
    | st.binary(min_size=8, max_size=8),
    st.binary(min_size=DATAGRAM_SIZE - 8, max_size=DATAGRAM_SIZE - 8),
)


@settings_(800)
@given(st.binary(max_size=300) | st.binary(min_size=124, max_size=124) | header_like)
def test_random_bytes_raise_only_protocol_errors_that_name_the_fault(data):
    for expect in (MsgType.COMMAND, MsgType.FEEDBACK):
        try:
            open_datagram(KEY, data, expect)
        except ProtocolError as exc:
            _assert_names_the_fault(exc, data, expect)
        else:  # pragma: no cover - a 2^-256 forgery
            raise AssertionError("random bytes decoded")
    r = LinkReceiver(KEY, LinkConfig(), S)
    verdict = r.receive(data, ADDR, 0, T0)
    assert verdict in ("malformed", "forged") and sum(r.counts.values()) == 1
    assert r.session is None and r.latest is None and r.last_valid_ns is None


u64 = st.integers(0, 2**64 - 1)
i64 = st.integers(-(2**63), 2**63 - 1)
any_float = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(EDGES)


@st.composite
def authentic(draw: st.DrawFn) -> tuple[bytes, MsgType]:
    if draw(st.booleans()):
        vals = draw(st.lists(any_float, min_size=7, max_size=7))
        mode, buttons = draw(st.integers(0, 255)), draw(st.integers(0, 255))
        return encode_command(KEY, draw(u64), draw(u64), draw(i64), mode, buttons, vals), (
            MsgType.COMMAND
        )
    w = draw(st.lists(any_float, min_size=6, max_size=6))
    st8 = st.integers(0, 255)
    d = encode_feedback(KEY, draw(u64), draw(u64), draw(i64), draw(u64), draw(st8), draw(st8), w)
    return d, MsgType.FEEDBACK


mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 8 * DATAGRAM_SIZE - 1)),
    st.tuples(st.just("set"), st.integers(0, DATAGRAM_SIZE - 1), st.integers(0, 255)),
    st.tuples(st.just("truncate"), st.integers(0, DATAGRAM_SIZE - 1)),
    st.tuples(st.just("extend"), st.binary(min_size=1, max_size=8)),
    st.tuples(st.just("insert"), st.integers(0, DATAGRAM_SIZE), st.binary(min_size=1, max_size=4)),
    st.tuples(st.just("delete"), st.integers(0, DATAGRAM_SIZE - 1), st.integers(1, 4)),
)


def _mutate(d: bytes, ops) -> bytes:
    b = bytearray(d)
    for op in ops:
        if op[0] == "flip" and op[1] // 8 < len(b):
            b[op[1] // 8] ^= 1 << (op[1] % 8)
        elif op[0] == "set" and op[1] < len(b):
            b[op[1]] = op[2]
        elif op[0] == "truncate":
            del b[op[1] :]
        elif op[0] == "extend":
            b += op[1]
        elif op[0] == "insert":
            b[op[1] : op[1]] = op[2]
        elif op[0] == "delete":
            del b[op[1] : op[1] + op[2]]
    return bytes(b)


def _same(a: Command | Feedback, b: Command | Feedback) -> bool:
    def key(m):
        return [bits(v) if isinstance(v, float) else v for v in _flat(m)]

    return key(a) == key(b)


def _flat(m):
    for f in m.__slots__:
        v = getattr(m, f)
        yield from v if isinstance(v, tuple) else (v,)


@pytest.mark.slow
@settings_(800)
@given(authentic(), st.lists(mutation, min_size=1, max_size=4))
def test_a_mutated_datagram_decodes_only_if_unchanged(original, ops):
    d, kind = original
    ref = open_datagram(KEY, d, kind)
    m = _mutate(d, ops)
    try:
        got = open_datagram(KEY, m, kind)
    except ProtocolError as exc:
        assert m != d
        _assert_names_the_fault(exc, m, kind)
        event(type(exc).__name__)
    else:
        assert m == d and _same(got, ref)
        event("unchanged")
    if kind is MsgType.COMMAND:  # the robot's receiver: one counter, nothing used
        r = LinkReceiver(KEY, LinkConfig(), S)
        verdict = r.receive(m, ADDR, 0, T0)
        assert sum(r.counts.values()) == 1 and r.counts[verdict] == 1
        if m != d:
            assert verdict in ("malformed", "forged") and r.session is None


@settings_(300)
@given(
    st.one_of(st.integers(), st.floats(), st.text(max_size=3), st.none()),
    st.sampled_from(["session", "seq", "send_ns", "mode", "buttons"]),
)
def test_encoding_a_field_that_does_not_fit_is_a_protocol_error_naming_it(value, field):
    kw = {"session": 1, "seq": 1, "send_ns": T0, "mode": 0, "buttons": 1} | {field: value}
    try:
        d = encode_command(KEY, values=BASE[0], **kw)
    except ProtocolError as exc:
        assert f"datagram field {field} = {value!r}: not an integer in " in str(exc)
        event("refused")
    else:
        assert isinstance(value, int) and len(d) == DATAGRAM_SIZE
        event("encoded")


# --------------------------------------------------------------------- fuzzing: safety rules

forces = st.lists(any_float, min_size=9, max_size=9).map(np.array)


@settings_(300)
@given(forces, forces, _finite_in(0.0, 1e3))
def test_force_rules_are_total_and_fail_safe(tau, dq, limit):
    with np.errstate(all="raise"):  # no floating-point warning either
        inc = force_increasing(tau, dq, limit)
        run = hard_limit_run(0, tau, limit)
    for i in range(9):
        t, s = tau[i], dq[i]
        over = not abs(t) <= limit
        pushes = (t > 0 and s > 0) or (t < 0 and s < 0) or math.isnan(s)
        pushes |= math.isnan(t) and s != 0.0
        assert (i in inc) == (over and pushes), (t, s)
    assert run == int(any(not abs(t) <= limit for t in tau))


# --------------------------------------------------------------------- fuzzing: teleop TOML

SCHEMA = {
    "link": [f.name for f in fields(LinkConfig)],
    "motion": [f.name for f in fields(MotionConfig)],
    "safety": [f.name for f in fields(SafetyConfig)],
    "feedback": [f.name for f in fields(FeedbackConfig)],
}
ident = st.sampled_from(["x", "joystick", "rate_hz", "listen_ms", "gain", "k_2"]) | st.text(
    "abz_019", min_size=1, max_size=8
)
scalar = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from([0, 1, 3, -1, 2**63 - 1, 10**30, -(10**400)]),  # beyond 64 bits too
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 0.02, 2.0, 8.5, 9.8, 1e308, TINY, INF, -INF, math.nan]),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["127.0.0.1:47010", "[::1]:5", "localhost", "h:99999", "h:-1", ":1"]),
)
value = scalar | st.lists(scalar, max_size=4) | st.dictionaries(ident, scalar, max_size=2)


def plausible(table: str, key: str) -> st.SearchStrategy:
    """Values of the right type for a known key, often near or beyond its range."""
    default = getattr(
        {
            "link": LinkConfig,
            "motion": MotionConfig,
            "safety": SafetyConfig,
            "feedback": FeedbackConfig,
        }[table](),
        key,
    )
    if isinstance(default, bool):
        return st.booleans()
    if isinstance(default, str):
        return st.sampled_from(["127.0.0.1:0", "[::1]:47010", "0.0.0.0:65535", "a:65536"])
    if isinstance(default, tuple):
        return st.lists(st.floats(-720, 720) | st.integers(-720, 720), min_size=2, max_size=4)
    typical = st.just(default) | st.floats(0.9 * default, 1.1 * default)
    wild = st.floats(-0.5 * default - 1e-3, 3.0 * default + 1e-3)
    wild |= st.integers(0, 2 * math.ceil(default) + 2)
    return typical | typical | wild | st.sampled_from([0, 1e-9, 1e6])


PLAUSIBLE = {(t, k): plausible(t, k) | plausible(t, k) | value for t in SCHEMA for k in SCHEMA[t]}
TABLES = st.sets(st.sampled_from(list(SCHEMA)), max_size=4)
KEYS = {t: st.sets(st.sampled_from(keys), max_size=4) for t, keys in SCHEMA.items()}


@st.composite
def teleop_docs(draw: st.DrawFn) -> dict:
    doc = {}
    for table in draw(TABLES):
        doc[table] = {k: draw(PLAUSIBLE[table, k]) for k in draw(KEYS[table])}
    unknown = draw(st.integers(0, 19))
    if unknown == 0:
        doc[draw(ident)] = draw(value)  # a top-level key or table
    elif unknown == 1 and doc:
        doc[draw(st.sampled_from(sorted(doc)))][draw(ident)] = draw(value)  # a key in a table
    return doc


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def to_toml(doc: dict) -> str:
    lines = []
    for k, v in doc.items():
        if not isinstance(v, dict):
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{_toml_key(k)}]")
            lines += [f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


text_edit = st.one_of(
    st.tuples(st.just("insert"), st.integers(0, 10**4), st.text(min_size=1, max_size=3)),
    st.tuples(st.just("delete"), st.integers(0, 10**4), st.integers(1, 5)),
    st.tuples(st.just("bytes"), st.integers(0, 10**4), st.binary(min_size=1, max_size=3)),
    st.tuples(
        st.just("append"),
        st.sampled_from(
            [
                "[safety]\nhard_limit_samples = 1" + "0" * 5000 + "\n",  # > 4300 digits
                "[link]\nlisten = " + "[" * 800 + "]" * 800 + "\n",  # too deep for tomllib
                "[motion]\nmaster_rotation_deg = [1e308, -0.0, 5e-324]\n",
                "[[safety]]\n",
                "\x00",
            ]
        ),
    ),
)


def _edit(text: str, edits) -> bytes:
    b = text.encode()
    for e in edits:
        if e[0] == "append":
            b += e[1].encode()
            continue
        i = e[1] % (len(b) + 1)
        if e[0] == "insert":
            b = b[:i] + e[2].encode() + b[i:]
        elif e[0] == "delete":
            b = b[:i] + b[i + e[2] :]
        else:
            b = b[:i] + e[2] + b[i:]
    return b


def _keys_of(v) -> set[str]:
    if isinstance(v, dict):
        return set(v) | {k for x in v.values() for k in _keys_of(x)}
    if isinstance(v, list):
        return {k for x in v for k in _keys_of(x)}
    return set()


def _names(msg: str, key: str) -> bool:
    k = re.escape(key)
    pattern = rf"'{k}'|\[{k}\]|\.{k}(?![A-Za-z0-9_])|(?<![A-Za-z0-9_]){k} ="
    return re.search(pattern, msg) is not None


_DIR = tempfile.TemporaryDirectory(prefix="teleop-fuzz-")
PATH = Path(_DIR.name) / "teleop.toml"


edits = st.lists(text_edit, min_size=1, max_size=3) | st.just([]) | st.just([]) | st.just([])


@pytest.mark.slow
@settings_(600)
@given(teleop_docs(), edits)
def test_any_teleop_toml_is_a_config_or_a_config_error_naming_the_fault(doc, edits):
    data = _edit(to_toml(doc), edits)
    PATH.write_bytes(data)
    try:
        cfg = TeleopConfig.from_toml(PATH)
    except ConfigError as exc:
        msg = str(exc)
        assert str(PATH) in msg and "\n" not in msg
        try:
            parsed = tomllib.loads(data.decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError, RecursionError):
            assert "not valid TOML" in msg
            event("not TOML")
            return
        # a schema error: it names the table or key at fault ('key', [table], .key, key =)
        rest = msg.replace(str(PATH), "FILE")
        assert any(_names(rest, k) for k in _keys_of(parsed)), msg
        event(type(exc).__name__)
    except ContinuumWrenchError as exc:  # pragma: no cover - a typed error of another kind
        raise AssertionError(f"not a ConfigError: {type(exc).__name__}: {exc}") from exc
    else:
        event("accepted")
        for part in (cfg.link, cfg.motion, cfg.safety, cfg.feedback):
            for f in fields(part):
                v = getattr(part, f.name)
                for x in v if isinstance(v, tuple) else (v,):
                    assert not isinstance(x, float) or math.isfinite(x), (f.name, x)
        assert cfg.safety.force_soft_limit_n <= cfg.safety.force_hard_limit_n
