"""The backend lifecycle as data: a transition table keyed by an Enum, a pure next_state.

::

    CLOSED --open--> CONNECTED (sensing) --enable--> ENABLED
       ^                 ^   |                         |
       |                 |   +------fault------+       |  disable -> CONNECTED
       +------close------+                     v       |
                        CONNECTED <--reset-- FAULT <---+ fault

``close`` is allowed from every state except CLOSED; reading samples is allowed in
CONNECTED, ENABLED and FAULT (sensing goes on while motion is off).
"""

from __future__ import annotations

import enum
from types import MappingProxyType

from continuum_wrench.errors import BackendStateError

__all__ = ["TRANSITIONS", "Event", "LifecycleState", "allowed_events", "next_state"]


class LifecycleState(enum.Enum):
    """Host-side state of a backend."""

    CLOSED = "closed"
    CONNECTED = "connected"  # link up, sensing, motion disabled
    ENABLED = "enabled"  # motion enabled, setpoints accepted
    FAULT = "fault"  # a fault is latched: motion disabled until reset


class Event(enum.Enum):
    """What can happen to a backend."""

    OPEN = "open"
    CLOSE = "close"
    ENABLE = "enable"
    DISABLE = "disable"
    FAULT = "fault"
    RESET = "reset"


_S, _E = LifecycleState, Event

#: (state, event) -> next state. Pairs not in the table are not allowed.
TRANSITIONS: MappingProxyType[tuple[LifecycleState, Event], LifecycleState] = MappingProxyType(
    {
        (_S.CLOSED, _E.OPEN): _S.CONNECTED,
        (_S.CONNECTED, _E.CLOSE): _S.CLOSED,
        (_S.CONNECTED, _E.ENABLE): _S.ENABLED,
        (_S.CONNECTED, _E.DISABLE): _S.CONNECTED,
        (_S.CONNECTED, _E.FAULT): _S.FAULT,
        (_S.CONNECTED, _E.RESET): _S.CONNECTED,
        (_S.ENABLED, _E.CLOSE): _S.CLOSED,
        (_S.ENABLED, _E.ENABLE): _S.ENABLED,
        (_S.ENABLED, _E.DISABLE): _S.CONNECTED,
        (_S.ENABLED, _E.FAULT): _S.FAULT,
        (_S.FAULT, _E.CLOSE): _S.CLOSED,
        (_S.FAULT, _E.DISABLE): _S.FAULT,
        (_S.FAULT, _E.FAULT): _S.FAULT,
        (_S.FAULT, _E.RESET): _S.CONNECTED,
    }
)


def next_state(state: LifecycleState, event: Event) -> LifecycleState:
    """The state after ``event`` in ``state``; BackendStateError if not allowed."""
    try:
        return TRANSITIONS[(state, event)]
    except KeyError:
        raise BackendStateError(f"cannot {event.value} a backend that is {state.value}") from None


def allowed_events(state: LifecycleState) -> frozenset[Event]:
    """Events allowed in ``state``."""
    return frozenset(e for (s, e) in TRANSITIONS if s is state)
