"""The master link's fault table (docs/protocol.md): a stale, a forged, a replayed and an
invalid command, each with its detection bound and its reaction, measured.

Bounds are measured with the receiver's injected stamps (the CLOCK_REALTIME and monotonic
readings the event loop passes in), reactions in cycles of the clock-free harness (1 kHz,
ideal actuators): never wall-clock time. For every case: the bad datagram is dropped in
the cycle it arrives, counted in its category, never becomes the newest command and moves
nothing; the robot holds after ``command_timeout_s`` (HOLD on the 21st cycle without a
fresh valid command), nothing latches (no FAULT), and a fresh valid command resumes.
Stale, forged and replayed datagrams do not keep the link alive (link loss, ARMED, after
``link_timeout_s``); invalid ones are authentic and do (HOLD until a valid command).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.link import LinkReceiver
from continuum_wrench.teleop.protocol import Buttons, Mode, encode_command
from continuum_wrench.teleop.safety import State, check_command

from .harness import ADDR, KEY, Harness

CFG = TeleopConfig()
T0 = 1_700_000_000 * 10**9
MOVE = [0.004, 0.004, 0.004, 1.0, 0.0, 0.0, 0.0]  # 4 mm of master travel, if it were used
REST = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
MS = 1_000_000


def rx() -> LinkReceiver:
    return LinkReceiver(KEY, CFG.link, CFG.safety)


def dg(seq: int, t: int, values=REST, session: int = 1, key: bytes = KEY) -> bytes:
    return encode_command(key, session, seq, t, Mode.POSE, Buttons.DEADMAN, values)


def smallest_rejected(accepts: Callable[[int], bool], lo: int, hi: int) -> int:
    """The smallest x in (lo, hi] with accepts(x) False, given accepts(lo) and not accepts(hi)
    (bisection on integer nanoseconds)."""
    assert accepts(lo) and not accepts(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if accepts(mid) else (lo, mid)
    return hi


# --------------------------------------------------------------------- detection bounds


@pytest.mark.parametrize("elapsed_s", [0.0, 1.0, 10.0])
def test_stale_bound_is_the_staleness_limit_plus_the_drift_allowance(elapsed_s):
    """Within a session a datagram is stale when its delay exceeds the session's best by
    more than staleness_limit_s (50 ms) + clock_drift_ppm (200 ppm) x the time since the
    best delay was seen; the clock offset (here 300 ms) does not matter."""
    off, e = 300 * MS, int(elapsed_s * 1e9)

    def accepts(late_ns: int) -> bool:
        r = rx()
        assert r.receive(dg(1, T0 - off), ADDR, 0, T0) == "accepted"
        verdict = r.receive(dg(2, T0 + e - off - late_ns), ADDR, e, T0 + e)
        assert verdict in ("accepted", "stale")
        return verdict == "accepted"

    bound = smallest_rejected(accepts, 0, 10**9)
    limit = int(CFG.link.staleness_limit_s * 1e9) + int(CFG.link.clock_drift_ppm * 1e-6 * e)
    assert bound == limit + 1  # 50_000_001, 50_200_000, 52_000_000 ns (allowance floored)
    print(f"stale after {elapsed_s:g} s: rejected from {bound} ns late")


@pytest.mark.parametrize("direction", [-1, 1])
def test_stale_bound_at_a_sessions_start_is_the_clock_tolerance(direction):
    """A session's first datagram must agree with the receiver's CLOCK_REALTIME within
    session_clock_tolerance_s (1 s), either way: this bounds replays of old recordings."""

    def accepts(off_ns: int) -> bool:
        r = rx()
        verdict = r.receive(dg(1, T0 + direction * off_ns), ADDR, 0, T0)
        assert verdict in ("accepted", "stale")
        assert (r.session is None) == (verdict == "stale")
        return verdict == "accepted"

    bound = smallest_rejected(accepts, 0, 10 * 10**9)
    assert bound == int(CFG.link.session_clock_tolerance_s * 1e9) + 1  # 1 s + 1 ns


def test_forged_bound_every_single_bit_flip_is_rejected_and_nothing_is_used():
    """Any change to an authentic datagram is detected: each of its 992 single-bit flips is
    dropped, header bits (bytes 0-7, checked first) as malformed, all others as forged; a
    wrong key is forged. A forged datagram starts no session and keeps no link alive."""
    d = dg(1, T0, MOVE)
    verdicts = {"malformed": 0, "forged": 0}
    for bit in range(8 * len(d)):
        bad = bytearray(d)
        bad[bit // 8] ^= 1 << (bit % 8)
        r = rx()
        v = r.receive(bytes(bad), ADDR, 0, T0)
        verdicts[v] += 1
        assert (v == "malformed") == (bit < 64)
        assert r.session is None and r.latest is None and r.last_valid_ns is None
    assert verdicts == {"malformed": 64, "forged": 928}
    r = rx()
    assert r.receive(dg(1, T0), ADDR, 0, T0) == "accepted"
    other_key = bytes(range(1, 33))
    assert r.receive(dg(2, T0, MOVE, key=other_key), ADDR, 5 * MS, T0) == "forged"
    assert r.last_valid_ns == 0 and r.latest.cmd.seq == 1


def test_replayed_bound_is_a_zero_window_then_ended_sessions_and_the_clock_tolerance():
    """Sequence numbers must strictly increase: a byte copy of the newest accepted datagram
    or any older one is replayed (a reordered one too: no window); after the session ends
    its datagrams are ended_session whatever their stamps; a recorded session replayed
    later than session_clock_tolerance_s after it was sent is stale."""
    r = rx()
    sent = [dg(seq, T0 + seq * MS) for seq in range(1, 11)]
    for seq, d in enumerate(sent, start=1):
        assert r.receive(d, ADDR, seq * MS, T0 + seq * MS) == "accepted"
    for d in sent:  # every earlier datagram, the newest included
        assert r.receive(d, ADDR, 11 * MS, T0 + 11 * MS) == "replayed"
    assert r.receive(dg(10, T0 + 12 * MS, MOVE), ADDR, 12 * MS, T0 + 12 * MS) == "replayed"
    assert r.receive(dg(11, T0 + 12 * MS), ADDR, 12 * MS, T0 + 12 * MS) == "accepted"
    assert r.counts["replayed"] == 11 and r.last_valid_ns == 12 * MS
    r.end_session("test")
    fresh = dg(99, T0 + 13 * MS, MOVE)  # even a fresh stamp and a new sequence
    assert r.receive(fresh, ADDR, 13 * MS, T0 + 13 * MS) == "ended_session"
    assert r.session is None
    # a recording of another session, replayed to a receiver that never saw it
    tol = int(CFG.link.session_clock_tolerance_s * 1e9)
    for late, verdict in ((tol, "accepted"), (tol + 1, "stale")):
        r2 = rx()
        assert r2.receive(dg(1, T0, session=5), ADDR, 0, T0 + late) == verdict


def test_invalid_bound_is_each_limit_at_binary64_precision():
    """The first float past each range is invalid (tests/teleop/test_fuzz.py checks every slot
    and mode, and any configured limit): |p| 2 m, |v| 1 m/s, |w| 20 rad/s, | |q| - 1 | 0.05."""
    s = CFG.safety
    from continuum_wrench.teleop.protocol import Command

    def ok(mode, values):
        return check_command(Command(1, 1, T0, mode, 1, tuple(values)), s) is None

    up = math.nextafter
    for limit, mode, slot in (
        (s.max_master_position_m, 0, 0),
        (s.max_master_speed_m_s, 1, 0),
        (s.max_master_rate_rad_s, 1, 3),
        (1.0 + s.quaternion_tolerance, 0, 3),
    ):
        vals = [0.0, 0.0, 0.0, 1.0 if mode == 0 else 0.0, 0.0, 0.0, 0.0]
        vals[slot] = limit
        assert ok(mode, vals)
        vals[slot] = up(limit, math.inf)
        assert not ok(mode, vals)
    assert not ok(0, [0, 0, 0, up(1.0 - s.quaternion_tolerance, 0.0), 0, 0, 0])
    for v in (math.nan, math.inf, -math.inf, 1e308):
        assert not ok(0, [v, 0, 0, 1, 0, 0, 0])


# --------------------------------------------------------------------- reactions


def _engaged() -> Harness:
    h = Harness()
    h.engage()
    for _ in range(3):
        h.pose()
        h.cycle()
    return h


def _stale(h: Harness) -> bytes:
    h.seq += 1
    late = int(h.cfg.link.staleness_limit_s * 1e9) + MS  # 51 ms old, new sequence number
    return encode_command(KEY, h.session, h.seq, h.now - late, Mode.POSE, Buttons.DEADMAN, MOVE)


def _forged(h: Harness) -> bytes:
    h.seq += 1
    wrong = bytes(range(100, 132))
    return encode_command(wrong, h.session, h.seq, h.now, Mode.POSE, Buttons.DEADMAN, MOVE)


def _replayed(h: Harness) -> bytes:  # the newest accepted datagram again, bit for bit
    return encode_command(KEY, h.session, h.seq, h.now, Mode.POSE, Buttons.DEADMAN, MOVE)


def _invalid(h: Harness) -> bytes:
    h.seq += 1
    past = [math.nextafter(h.cfg.safety.max_master_position_m, math.inf), 0, 0, 1, 0, 0, 0]
    return encode_command(KEY, h.session, h.seq, h.now, Mode.POSE, Buttons.DEADMAN, past)


CASES = {
    # category: (datagram maker, keeps the link alive, the /events code of its drop report)
    "stale": (_stale, False, "LINK_DROP"),
    "forged": (_forged, False, "LINK_DROP"),
    "replayed": (_replayed, False, "LINK_DROP"),
    "invalid": (_invalid, True, "TELEOP_REFUSED_INVALID"),
}


@pytest.mark.parametrize("category", list(CASES))
def test_reaction_to_a_stream_of_bad_commands(category):
    """One bad datagram per cycle (each would move the tip 2 mm if it were used) after the
    last valid command: dropped and counted in the cycle it arrives, no setpoint change,
    HOLD on the 21st cycle, link loss on the 501st (not for invalid: authentic), one drop
    report per log_interval_s, no FAULT; a valid command resumes (before link loss)."""
    make, keeps_link, code = CASES[category]
    timeout = round(CFG.safety.command_timeout_s * 1000)  # 20 cycles
    link = round(CFG.link.link_timeout_s * 1000)  # 500 cycles
    interval = round(CFG.link.log_interval_s * 1000)  # 1000 cycles
    n = 2 * interval + 100 if keeps_link else link + 100
    h = _engaged()
    q0, good, n_sp, n_ev = h.q.copy(), h.rx.latest, len(h.setpoints), len(h.codes())
    states, reports = [], []
    for i in range(n):
        before = dict(h.rx.counts)
        verdict = h.rx.receive(make(h), ADDR, h.now, h.now)
        if not keeps_link and h.rx.session is None:  # after link loss: the session is over
            assert verdict == ("forged" if category == "forged" else "ended_session")
        else:
            assert verdict == category, (i, verdict)
        assert sum(h.rx.counts[k] - before[k] for k in h.rx.counts) == 1
        out = h.cycle()
        states.append(h.ctl.state)
        mine = f"dropped: {category} "
        reports += [i for _l, c, t in out.events if c == code and mine in t + " "]
    codes = h.codes()[n_ev:]
    # no motion, nothing used
    assert h.rx.latest is None if not keeps_link else h.rx.latest is good
    assert all(np.array_equal(q, q0) for _t, q in h.setpoints[n_sp:]) and np.array_equal(h.q, q0)
    # reaction in cycles
    first_hold = states.index(State.HOLD)
    assert first_hold == timeout and all(s is State.ENGAGED for s in states[:first_hold])
    assert State.FAULT not in states and "TELEOP_FAULT" not in codes
    if keeps_link:
        assert all(s is State.HOLD for s in states[first_hold:]) and "LINK_LOST" not in codes
    else:
        lost = states.index(State.ARMED)
        assert lost == link and all(s is State.HOLD for s in states[first_hold:lost])
        assert "LINK_LOST" in codes
    # rate-limited report: the first in the cycle of the first drop, then one per interval
    drops = n if keeps_link or category == "forged" else link  # then ended_session
    assert reports == list(range(0, drops, interval))
    print(
        f"{category}: {h.rx.counts[category]} dropped, HOLD at cycle {first_hold + 1}, "
        f"{'no link loss' if keeps_link else f'link lost at cycle {states.index(State.ARMED) + 1}'}"
        f", {len(reports)} {code} report(s), max |dq| 0"
    )


@pytest.mark.parametrize("category", list(CASES))
def test_nothing_latches_a_valid_command_resumes_in_its_cycle(category):
    make, _keeps, _code = CASES[category]
    h = _engaged()
    for _ in range(100):  # HOLD after 20 cycles; before link loss
        h.rx.receive(make(h), ADDR, h.now, h.now)
        h.cycle()
    assert h.ctl.state is State.HOLD
    assert h.pose((0.001, 0.0, 0.0)) == "accepted"
    h.cycle()
    assert h.ctl.state is State.ENGAGED


def test_the_bad_streams_would_have_moved_the_tip():
    """Control: the same stream, valid, moves the actuators (the no-motion checks bite)."""
    h = _engaged()
    q0 = h.q.copy()
    for _ in range(50):
        assert h.command(MOVE) == "accepted"
        h.cycle()
    assert np.abs(h.q - q0).max() > 1e-5
