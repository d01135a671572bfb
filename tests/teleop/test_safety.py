"""The supervisor's transition table, exhaustively, and its pure rules."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.teleop.config import SafetyConfig
from continuum_wrench.teleop.protocol import Command
from continuum_wrench.teleop.safety import (
    TRANSITIONS,
    Event,
    State,
    check_command,
    cycle_events,
    force_increasing,
    hard_limit_run,
    next_state,
)

S, E = State, Event

#: the expected table, written out pair by pair (what the docs promise)
EXPECTED = {
    S.DISABLED: {E.ENABLE: S.ARMED, E.FAULT: S.FAULT},
    S.ARMED: {E.DISABLE: S.DISABLED, E.DEADMAN_PRESS: S.ENGAGED, E.FAULT: S.FAULT},
    S.ENGAGED: {
        E.DISABLE: S.DISABLED,
        E.DEADMAN_RELEASE: S.ARMED,
        E.TIMEOUT: S.HOLD,
        E.LINK_LOST: S.ARMED,
        E.FAULT: S.FAULT,
    },
    S.HOLD: {
        E.DISABLE: S.DISABLED,
        E.DEADMAN_PRESS: S.ENGAGED,
        E.DEADMAN_RELEASE: S.ARMED,
        E.COMMAND: S.ENGAGED,
        E.LINK_LOST: S.ARMED,
        E.FAULT: S.FAULT,
    },
    S.FAULT: {E.RESET: S.DISABLED},
}


@pytest.mark.parametrize(("state", "event"), list(itertools.product(State, Event)))
def test_every_state_event_pair(state, event):
    assert (state, event) in TRANSITIONS
    assert next_state(state, event) is EXPECTED[state].get(event, state)


def test_the_table_has_exactly_the_state_event_pairs():
    assert len(TRANSITIONS) == len(State) * len(Event)


def test_faults_latch_and_only_reset_leaves_them():
    for st_ in State:
        assert next_state(st_, E.FAULT) is S.FAULT
    for ev in Event:
        assert next_state(S.FAULT, ev) is (S.DISABLED if ev is E.RESET else S.FAULT)


def test_engaged_is_entered_only_by_a_press_or_a_fresh_command_in_hold():
    entries = {(s, e) for (s, e), n in TRANSITIONS.items() if n is S.ENGAGED and s is not S.ENGAGED}
    assert entries == {(S.ARMED, E.DEADMAN_PRESS), (S.HOLD, E.DEADMAN_PRESS), (S.HOLD, E.COMMAND)}


NETWORK = [E.DEADMAN_PRESS, E.DEADMAN_RELEASE, E.COMMAND, E.TIMEOUT, E.LINK_LOST]


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(NETWORK), max_size=40), st.sampled_from([S.DISABLED, S.FAULT]))
def test_the_network_alone_never_starts_motion(events, start):
    state = start
    for ev in events:
        state = next_state(state, ev)
        assert state is start


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(list(Event)), max_size=60))
def test_engaged_needs_an_enable_and_a_press_since_the_last_disable_or_fault(events):
    state = S.DISABLED
    enabled = pressed = False
    for ev in events:
        if ev in (E.DISABLE, E.FAULT) or (ev is E.RESET and state is S.FAULT):
            enabled = pressed = False
        if ev is E.ENABLE and state is S.DISABLED:
            enabled, pressed = True, False
        if ev is E.DEADMAN_PRESS and state in (S.ARMED, S.HOLD) and enabled:
            pressed = True
        if ev in (E.LINK_LOST, E.DEADMAN_RELEASE) and state in (S.ENGAGED, S.HOLD):
            pressed = False
        state = next_state(state, ev)
        if state is S.ENGAGED:
            assert enabled and pressed


def test_cycle_events_priority_and_edges():
    base = dict(fault=False, enabled=True, link_lost=False, fresh=True)
    assert cycle_events(**base, deadman=True, previous_deadman=False) == [E.ENABLE, E.DEADMAN_PRESS]
    assert cycle_events(**base, deadman=True, previous_deadman=True) == [E.ENABLE, E.COMMAND]
    assert cycle_events(**base, deadman=False, previous_deadman=True) == [
        E.ENABLE,
        E.DEADMAN_RELEASE,
    ]
    stale = dict(base, fresh=False)
    assert cycle_events(**stale, deadman=True, previous_deadman=False) == [E.ENABLE, E.TIMEOUT]
    allof = cycle_events(
        fault=True,
        enabled=False,
        link_lost=True,
        fresh=False,
        deadman=False,
        previous_deadman=False,
        reset=True,
    )
    assert allof == [E.RESET, E.FAULT, E.DISABLE, E.LINK_LOST, E.TIMEOUT]


def _cmd(mode, values, buttons=1):
    return Command(1, 1, 0, mode, buttons, tuple(values))


def test_check_command_rejects_whole_commands():
    cfg = SafetyConfig()
    ok_pose = [0.01, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert check_command(_cmd(0, ok_pose), cfg) is None
    assert check_command(_cmd(1, [0.01, 0, 0, 0.1, 0, 0, 0]), cfg) is None
    for mode, vals, why in [
        (0, [float("nan"), 0, 0, 1, 0, 0, 0], "non-finite"),
        (0, [0, 0, 0, float("inf"), 0, 0, 0], "non-finite"),
        (0, [3.0, 0, 0, 1, 0, 0, 0], "master position"),
        (0, [0, 0, 0, 0.5, 0, 0, 0], "quaternion"),
        (1, [2.0, 0, 0, 0, 0, 0, 0], "twist speed"),
        (1, [0, 0, 0, 0, 0, 50.0, 0], "twist rate"),
        (1, [0, 0, 0, 0, 0, 0, 1.0], "7th value"),
        (5, ok_pose, "unknown mode"),
    ]:
        assert why in check_command(_cmd(mode, vals), cfg)
    assert "button" in check_command(_cmd(0, ok_pose, buttons=0x10), cfg)


def test_force_increasing_allows_retreat():
    tau = [9.0, -9.0, 1.0]
    assert force_increasing(tau, [1e-6, 0.0, 1e-6], 8.5) == [0]  # pushing a compressed one
    assert force_increasing(tau, [0.0, -1e-6, 0.0], 8.5) == [1]  # pulling a tensioned one
    assert force_increasing(tau, [-1e-6, 1e-6, 1.0], 8.5) == []  # retreat on both
    assert force_increasing(tau, [1e-6, -1e-6, 0.0], 9.5) == []  # below the soft limit


def test_hard_limit_run_counts_consecutive_samples():
    run = 0
    for tau, expect in [([10.0], 1), ([10.0], 2), ([1.0], 0), ([-10.0], 1), ([-10.0], 2)]:
        run = hard_limit_run(run, tau, 9.8)
        assert run == expect
