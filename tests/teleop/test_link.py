"""The robot's receiver: every drop category, sessions, rate-limited reports (pure)."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.link import DROP_CATEGORIES, DropLog, LinkReceiver
from continuum_wrench.teleop.protocol import encode_command

KEY = bytes(range(32))
CFG = TeleopConfig()
T0 = 1_700_000_000 * 10**9  # a CLOCK_REALTIME reading
POSE = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
A = ("127.0.0.1", 40000)


def cmd(session=1, seq=1, t=T0, values=POSE, key=KEY, mode=0, buttons=1):
    return encode_command(key, session, seq, t, mode, buttons, values)


def rx():
    return LinkReceiver(KEY, CFG.link, CFG.safety)


def test_a_session_starts_and_sequences_must_increase():
    r = rx()
    assert r.receive(cmd(seq=5), A, 0, T0) == "accepted"
    assert r.session == 1 and r.latest.cmd.seq == 5
    assert r.receive(cmd(seq=5, t=T0 + 1000), A, 1, T0 + 1000) == "replayed"
    assert r.receive(cmd(seq=4, t=T0 + 1000), A, 1, T0 + 1000) == "replayed"
    assert r.receive(cmd(seq=6, t=T0 + 1000), A, 1, T0 + 1000) == "accepted"
    assert r.counts["replayed"] == 2 and r.counts["accepted"] == 2


def test_staleness_is_measured_against_the_sessions_best_delay():
    r = rx()
    # the two clocks differ by 300 ms: only the extra delay counts, not the offset
    off = 300_000_000
    assert r.receive(cmd(seq=1, t=T0 - off), A, 0, T0) == "accepted"
    late = CFG.link.staleness_limit_s * 1e9
    assert r.receive(cmd(seq=2, t=T0 - off), A, 0, T0 + int(late * 0.9)) == "accepted"
    assert r.receive(cmd(seq=3, t=T0 - off), A, 0, T0 + int(late * 1.1)) == "stale"
    assert r.counts["stale"] == 1


def test_a_session_start_must_agree_with_the_receivers_clock():
    r = rx()
    far = int(CFG.link.session_clock_tolerance_s * 1e9) + 1
    assert r.receive(cmd(t=T0 - far), A, 0, T0) == "stale"
    assert r.session is None and r.latest is None


def test_a_second_session_is_refused_until_the_operator_accepts_it():
    r = rx()
    assert r.receive(cmd(session=1, seq=1), A, 0, T0) == "accepted"
    assert r.receive(cmd(session=2, seq=1), ("10.0.0.2", 1), 1, T0) == "foreign_session"
    assert r.receive(cmd(session=2, seq=2), ("10.0.0.2", 1), 2, T0) == "foreign_session"
    assert r.session == 1 and r.latest.cmd.session == 1
    notes = r.poll(3)
    assert sum(code == "LINK_SESSION_REFUSED" for _l, code, _t in notes) == 1
    assert r.accept_pending()
    assert r.session == 2
    assert r.receive(cmd(session=2, seq=2), ("10.0.0.2", 1), 4, T0) == "replayed"
    assert r.receive(cmd(session=2, seq=3), ("10.0.0.2", 1), 4, T0) == "accepted"
    # the replaced session can never come back
    assert r.receive(cmd(session=1, seq=99), A, 5, T0) == "ended_session"


def test_after_link_loss_the_old_session_is_ended_and_a_new_one_may_start():
    r = rx()
    r.receive(cmd(session=1, seq=1), A, 0, T0)
    r.end_session("test")
    assert r.receive(cmd(session=1, seq=2), A, 1, T0) == "ended_session"
    assert r.receive(cmd(session=3, seq=1), A, 1, T0) == "accepted"


def test_invalid_commands_are_authentic_but_rejected_whole():
    r = rx()
    r.receive(cmd(seq=1), A, 0, T0)
    for i, bad in enumerate(
        [
            [math.nan, 0, 0, 1, 0, 0, 0],
            [math.inf, 0, 0, 1, 0, 0, 0],
            [5.0, 0, 0, 1, 0, 0, 0],  # beyond max_master_position_m
            [0, 0, 0, 2.0, 0, 0, 0],  # not a unit quaternion
        ]
    ):
        assert r.receive(cmd(seq=2 + i, values=bad), A, 1, T0) == "invalid"
    assert r.receive(cmd(seq=9, mode=7), A, 1, T0) == "invalid"
    assert r.receive(cmd(seq=10, buttons=0x80), A, 1, T0) == "invalid"
    assert r.receive(cmd(seq=11, mode=1, values=[2.0, 0, 0, 0, 0, 0, 0]), A, 1, T0) == "invalid"
    assert r.latest.cmd.seq == 1 and r.counts["invalid"] == 7


def test_ten_thousand_bad_datagrams_are_counted_by_category_and_change_nothing():
    r = rx()
    r.receive(cmd(seq=100), A, 0, T0)
    good = r.latest
    rng = np.random.default_rng(1)
    expect = dict.fromkeys(DROP_CATEGORIES, 0)
    for i in range(10_000):
        kind = i % 5
        if kind == 0:  # forged: right format, wrong key
            d, cat = cmd(seq=200 + i, key=bytes(rng.integers(0, 256, 32, dtype=np.uint8))), "forged"
        elif kind == 1:  # replayed: an authentic old datagram
            d, cat = cmd(seq=int(rng.integers(0, 101))), "replayed"
        elif kind == 2:  # stale: authentic, sent long ago
            d, cat = cmd(seq=10**6 + i, t=T0 - 10**9), "stale"
        elif kind == 3:  # malformed: random bytes of random length
            d, cat = (
                bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)),
                ("malformed"),
            )
        else:  # truncated authentic datagram
            d, cat = cmd(seq=200 + i)[: int(rng.integers(0, 123))], "malformed"
        assert r.receive(d, A, 1, T0 + 10**9) == cat
        expect[cat] += 1
    # the stale ones carried higher sequence numbers but were dropped before use
    assert r.latest is good
    assert {k: r.counts[k] for k in DROP_CATEGORIES} == expect
    assert r.counts["accepted"] == 1


def test_drop_reports_are_rate_limited_per_category():
    log = DropLog(interval_ns=10**9)
    for _ in range(500):
        log.note("forged")
    first = log.poll(0)
    assert len(first) == 1 and "500 datagram(s) dropped: forged" in first[0][2]
    for t in range(1, 999):
        log.note("forged")
        assert log.poll(t * 10**6) == []
    log.note("replayed")
    assert [x[2] for x in log.poll(999 * 10**6)] == ["1 datagram(s) dropped: replayed"]
    later = log.poll(10**9)
    assert len(later) == 1 and "998 datagram(s) dropped: forged" in later[0][2]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(1, 50)), min_size=1, max_size=60))
def test_accepted_sequences_strictly_increase_whatever_arrives(events):
    r = rx()
    seen = []
    for session, seq in events:
        if r.receive(cmd(session=session, seq=seq), A, 0, T0) == "accepted":
            seen.append((r.session, seq))
    for (s1, q1), (s2, q2) in itertools.pairwise(seen):
        assert s1 == s2 and q2 > q1
