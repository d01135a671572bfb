"""The robot's end of the master link: UDP receive, authentication, sessions, drop counts.

:class:`LinkReceiver` decides on every datagram, in this order, and counts each outcome
before any field of a dropped datagram is used:

1. ``malformed``: wrong size, magic, version, type or payload length (fixed header only)
2. ``forged``: the HMAC-SHA256 tag does not verify (``hmac.compare_digest``)
3. ``ended_session``: a session id that has already ended (link loss or replaced)
4. ``stale`` at a session's start: sender and receiver CLOCK_REALTIME differ by more than
   ``session_clock_tolerance_s``
5. ``foreign_session``: an authentic datagram of another session while one is active;
   kept as the *pending* session, which the operator may accept (:meth:`accept_pending`)
6. ``replayed``: sequence not greater than the session's newest accepted one
7. ``stale``: older than ``staleness_limit_s`` beyond the session's best one-way delay
8. ``invalid``: authentic and fresh but rejected whole by the safety rules
   (non-finite, out of range, unknown mode: :func:`teleop.safety.check_command`)

Every datagram ends in exactly one of :attr:`LinkReceiver.counts` (``accepted`` or one drop
category), whatever it holds; :meth:`LinkReceiver.receive` never raises, so nothing escapes
the event loop's reader as a traceback.

Clocks (docs/teleop.md): the send time is the sender's CLOCK_REALTIME. A session's first
datagram must agree with the receiver's CLOCK_REALTIME within the tolerance (this bounds
replays of recorded sessions). Within a session, d = t_receive - t_send is the one-way delay
plus the clock offset; its minimum over the session (allowed to grow by
``clock_drift_ppm``) is the best delay, and a datagram whose d exceeds it by more than
``staleness_limit_s`` is stale. So only the drift between the clocks matters during a
session, not their offset. Timeouts use the receiver's monotonic clock.

The receiver reads no clock: the endpoint in the event loop (:class:`MasterLink`) stamps
each datagram with ``time.monotonic_ns()`` and ``time.time_ns()`` when it reads it.
"""

from __future__ import annotations

import asyncio
import collections
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from continuum_wrench.errors import AuthenticationError, InputError, ProtocolError
from continuum_wrench.teleop.config import LinkConfig, SafetyConfig, parse_address
from continuum_wrench.teleop.protocol import Command, MsgType, open_datagram
from continuum_wrench.teleop.safety import check_command

__all__ = ["DROP_CATEGORIES", "DropLog", "LinkReceiver", "MasterLink", "Received"]

#: every way a datagram is dropped, in the order they are checked
DROP_CATEGORIES = (
    "malformed",
    "forged",
    "ended_session",
    "foreign_session",
    "replayed",
    "stale",
    "invalid",
)
ENDED_MEMORY = 4096  # ended session ids remembered


@dataclass(frozen=True, slots=True)
class Received:
    """The newest accepted command and when it arrived (receiver's monotonic clock)."""

    cmd: Command
    recv_ns: int
    addr: Any  # the sender's address: feedback goes there


class DropLog:
    """Rate-limited reports of drops: at most one per category per interval (first at once).

    Code ``LINK_DROP``, or ``TELEOP_REFUSED_INVALID`` for authentic commands that the safety
    rules rejected whole; the text says how many since the last report and why."""

    def __init__(self, interval_ns: int) -> None:
        self.interval_ns = interval_ns
        self._pending: dict[str, int] = {}
        self._last: dict[str, int] = {}
        self._why: dict[str, str] = {}

    def note(self, category: str, why: str = "") -> None:
        self._pending[category] = self._pending.get(category, 0) + 1
        if why:
            self._why[category] = why

    def poll(self, now_ns: int) -> list[tuple[str, str, str]]:
        """(level, code, text) reports due now."""
        out = []
        for cat, n in list(self._pending.items()):
            last = self._last.get(cat)
            if last is not None and now_ns - last < self.interval_ns:
                continue
            why = self._why.pop(cat, "")
            # authentic commands rejected whole are refusals of the safety rules
            code = "TELEOP_REFUSED_INVALID" if cat == "invalid" else "LINK_DROP"
            out.append(
                (
                    "warn",
                    code,
                    f"{n} datagram(s) dropped: {cat}" + (f" (last: {why})" if why else ""),
                )
            )
            self._last[cat] = now_ns
            del self._pending[cat]
        return out


class LinkReceiver:
    """Per-datagram decisions and session state (pure: times are passed in)."""

    def __init__(self, key: bytes, link: LinkConfig, safety: SafetyConfig) -> None:
        self.key = key
        self.cfg = link
        self.safety = safety
        self.counts: dict[str, int] = dict.fromkeys(("accepted", *DROP_CATEGORIES), 0)
        self.drops = DropLog(int(link.log_interval_s * 1e9))
        self.notices: list[tuple[str, str, str]] = []  # session events for /events
        self.session: int | None = None
        self.latest: Received | None = None
        self.last_valid_ns: int | None = None  # any authentic datagram of the session
        self.pending: tuple[Command, Any, int, int] | None = None  # cmd, addr, mono, real
        self._last_seq = 0
        self._best_delay_ns = 0
        self._best_at_ns = 0
        self._ended: set[int] = set()
        self._ended_order: collections.deque[int] = collections.deque()
        self._stale_ns = int(link.staleness_limit_s * 1e9)
        self._tolerance_ns = int(link.session_clock_tolerance_s * 1e9)
        self._drift = link.clock_drift_ppm * 1e-6

    # ------------------------------------------------------------------ decisions
    def _drop(self, category: str, why: str = "") -> str:
        self.counts[category] += 1
        self.drops.note(category, why)
        return category

    def receive(self, data: bytes, addr: Any, mono_ns: int, real_ns: int) -> str:
        """Decide on one datagram; returns ``accepted`` or the drop category.

        Total: whatever the datagram holds, exactly one counter of :attr:`counts` grows by
        one and nothing is raised. An error that escaped the checks (a bug) drops the
        datagram, as ``malformed`` before the tag has verified and as ``invalid`` after
        (with the error in the drop report), and never makes it the newest command.
        """
        try:
            cmd = open_datagram(self.key, data, MsgType.COMMAND)
        except AuthenticationError:
            return self._drop("forged")
        except ProtocolError as exc:
            return self._drop("malformed", str(exc))
        except Exception as exc:  # not a bytes-like datagram: still one counter, no traceback
            return self._drop("malformed", f"undecodable ({type(exc).__name__}: {exc})")
        if not isinstance(cmd, Command):  # open_datagram(COMMAND) decodes only commands
            return self._drop("malformed", "not a command")
        try:
            category, why = self._decide(cmd, addr, mono_ns, real_ns)
        except Exception as exc:  # defensive: a bug in the checks must not escape the loop
            category, why = "invalid", f"check failed ({type(exc).__name__}: {exc})"
        if category != "accepted":
            return self._drop(category, why)
        self.counts["accepted"] += 1
        self.latest = Received(cmd, mono_ns, addr)
        return "accepted"

    def _decide(self, cmd: Command, addr: Any, mono_ns: int, real_ns: int) -> tuple[str, str]:
        """(category, why) of an authentic command; updates the session, counts nothing."""
        if cmd.session in self._ended:
            return "ended_session", ""
        if self.session is None or cmd.session != self.session:
            if abs(real_ns - cmd.send_ns) > self._tolerance_ns:
                return "stale", "session start outside the clock tolerance"
            if self.session is not None:
                if self.pending is None or self.pending[0].session != cmd.session:
                    self.notices.append(
                        (
                            "warn",
                            "LINK_SESSION_REFUSED",
                            f"session {cmd.session:016x} from {addr} refused: session "
                            f"{self.session:016x} is active (the operator may accept it)",
                        )
                    )
                if self.pending is None or cmd.seq > self.pending[0].seq:
                    self.pending = (cmd, addr, mono_ns, real_ns)
                return "foreign_session", ""
            self._start(cmd, addr, real_ns, "started")
        elif cmd.seq <= self._last_seq:
            return "replayed", ""
        else:
            delay = real_ns - cmd.send_ns
            best = self._best_delay_ns + int(self._drift * (real_ns - self._best_at_ns))
            if delay - best > self._stale_ns:
                return "stale", f"{(delay - best) * 1e-6:.1f} ms late"
            if delay < best:
                self._best_delay_ns, self._best_at_ns = delay, real_ns
        self._last_seq = cmd.seq
        self.last_valid_ns = mono_ns
        why = check_command(cmd, self.safety)
        if why is not None:
            return "invalid", why
        return "accepted", ""

    def _start(self, cmd: Command, addr: Any, real_ns: int, how: str) -> None:
        self.session = cmd.session
        self._last_seq = 0
        self._best_delay_ns = real_ns - cmd.send_ns
        self._best_at_ns = real_ns
        self.latest = None
        self.notices.append(
            ("info", "LINK_SESSION", f"session {cmd.session:016x} from {addr} {how}")
        )

    def end_session(self, reason: str) -> None:
        """End the active session (link loss); its id is never accepted again."""
        if self.session is None:
            return
        self._remember(self.session)
        self.notices.append(("warn", "LINK_LOST", f"session {self.session:016x} ended: {reason}"))
        self.session = None
        self.latest = None
        self.last_valid_ns = None

    def _remember(self, session: int) -> None:
        self._ended.add(session)
        self._ended_order.append(session)
        while len(self._ended_order) > ENDED_MEMORY:
            self._ended.discard(self._ended_order.popleft())

    def accept_pending(self) -> bool:
        """The operator accepts the pending session: it replaces the active one (ended)."""
        if self.pending is None:
            return False
        cmd, addr, mono_ns, real_ns = self.pending
        self.pending = None
        if self.session is not None:
            self._remember(self.session)
        self._start(cmd, addr, real_ns, "accepted by the operator")
        self._last_seq = cmd.seq
        self.last_valid_ns = mono_ns
        return True

    def poll(self, now_ns: int) -> list[tuple[str, str, str]]:
        """Session notices and the rate-limited drop reports due now."""
        out = self.notices
        self.notices = []
        if self.drops._pending:
            out.extend(self.drops.poll(now_ns))
        return out


class MasterLink:
    """The UDP endpoint in the service's event loop (bound to 127.0.0.1 by default).

    A non-blocking socket watched with ``loop.add_reader``; each readiness drains up to
    ``DRAIN_MAX`` datagrams (asyncio's datagram transport reads one per loop iteration,
    which a flood, or a master faster than the loop, would overflow). The receive buffer
    is enlarged to absorb bursts.
    """

    DRAIN_MAX = 512
    RCVBUF_BYTES = 1 << 20

    def __init__(self, receiver: LinkReceiver, sock: socket.socket) -> None:
        self.receiver = receiver
        self.sock = sock
        self.socket_errors = [0]
        self.sent = 0
        self.send_dropped = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._address: tuple[str, int] = ("", 0)

    @classmethod
    async def open(
        cls, key: bytes, link: LinkConfig, safety: SafetyConfig, listen: str | None = None
    ) -> MasterLink:
        """Bind ``listen`` (default ``link.listen``) and start receiving."""
        host, port = parse_address(listen or link.listen, "listen address")
        receiver = LinkReceiver(key, link, safety)
        try:
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
            sock = socket.socket(info[0], socket.SOCK_DGRAM)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, cls.RCVBUF_BYTES)
                sock.setblocking(False)
                sock.bind(info[4])
            except OSError:
                sock.close()
                raise
        except OSError as exc:
            raise InputError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
        self = cls(receiver, sock)
        self._address = sock.getsockname()[:2]
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(sock.fileno(), self._drain)
        return self

    def _drain(self) -> None:
        rx, sock = self.receiver, self.sock
        for _ in range(self.DRAIN_MAX):
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                self.socket_errors[0] += 1
                return
            rx.receive(data, addr, time.monotonic_ns(), time.time_ns())  # total: never raises

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        return self._address

    def send(self, data: bytes, addr: Any) -> None:
        """Send one datagram (non-blocking; a full socket buffer drops it, counted)."""
        try:
            self.sock.sendto(data, addr)
            self.sent += 1
        except (BlockingIOError, InterruptedError):
            self.send_dropped += 1
        except OSError:
            self.socket_errors[0] += 1

    def close(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self.sock.fileno())
            self._loop = None
        self.sock.close()


#: what the controller needs to send feedback: (datagram, address) -> None
FeedbackSend = Callable[[bytes, Any], None]
