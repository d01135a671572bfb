"""A Python master: sends authenticated commands and verifies the robot's force feedback.

>>> from continuum_wrench.teleop import MasterClient, load_key
>>> with MasterClient(("127.0.0.1", 47010), load_key("teleop.key")) as master:  # doctest: +SKIP
...     master.send_pose([0.0, 0.0, 0.0], deadman=False)   # release first: a press engages
...     master.send_pose([0.001, 0.0, 0.0], deadman=True)
...     fb = master.poll()                                   # newest valid feedback or None

A new client is a new session (a random 64-bit id); the sequence starts at 1 and every
datagram carries the sender's CLOCK_REALTIME. Feedback is accepted only when its tag
verifies, it belongs to this session and its sequence increases; the rest is counted in
:attr:`MasterClient.counts` by the same categories as the robot's receiver.
"""

from __future__ import annotations

import secrets
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

from continuum_wrench.errors import AuthenticationError, InputError, ProtocolError
from continuum_wrench.teleop.protocol import (
    DATAGRAM_SIZE,
    Buttons,
    Feedback,
    Mode,
    MsgType,
    encode_command,
    open_datagram,
)

__all__ = ["MasterClient"]


class MasterClient:
    """One master session over UDP to the robot at ``address`` (host, port)."""

    def __init__(
        self,
        address: tuple[str, int],
        key: bytes,
        *,
        session: int | None = None,
        realtime_ns: Callable[[], int] = time.time_ns,
        bind: tuple[str, int] = ("", 0),
    ) -> None:
        self.address = address
        self.key = key
        self.session = secrets.randbits(64) if session is None else int(session)
        self.seq = 0
        self.realtime_ns = realtime_ns
        try:
            host = socket.getaddrinfo(address[0], address[1], type=socket.SOCK_DGRAM)[0]
        except (OSError, IndexError) as exc:
            raise InputError(f"cannot resolve master link address {address}: {exc}") from exc
        self.sock = socket.socket(host[0], socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if bind != ("", 0):
            self.sock.bind(bind)
        self._target = host[4]
        self._fb_seq = 0
        self.latest: Feedback | None = None
        self.received = 0
        self.counts: dict[str, int] = {
            "accepted": 0,
            "malformed": 0,
            "forged": 0,
            "foreign_session": 0,
            "replayed": 0,
        }

    # ------------------------------------------------------------------ sending
    def send(self, mode: int, buttons: int, values: Sequence[float]) -> int:
        """Send one command; returns its sequence number."""
        self.seq += 1
        data = encode_command(
            self.key, self.session, self.seq, self.realtime_ns(), mode, buttons, list(values)
        )
        try:
            self.sock.sendto(data, self._target)
        except BlockingIOError:
            pass  # a full socket buffer drops the datagram, like the network would
        except OSError as exc:  # e.g. ECONNREFUSED from an earlier ICMP error: retry later
            if exc.errno not in (111,):
                raise
        return self.seq

    def send_pose(
        self,
        position_m: Sequence[float],
        orientation_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
        *,
        deadman: bool,
        clutch: bool = False,
    ) -> int:
        """A POSE command: master position (m) and orientation (unit quaternion w, x, y, z)."""
        buttons = (Buttons.DEADMAN if deadman else 0) | (Buttons.CLUTCH if clutch else 0)
        return self.send(Mode.POSE, buttons, [*position_m, *orientation_wxyz])

    def send_twist(
        self,
        linear_m_s: Sequence[float],
        angular_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        deadman: bool,
        clutch: bool = False,
    ) -> int:
        """A TWIST command: linear (m/s) and angular (rad/s) velocity of the master."""
        buttons = (Buttons.DEADMAN if deadman else 0) | (Buttons.CLUTCH if clutch else 0)
        return self.send(Mode.TWIST, buttons, [*linear_m_s, *angular_rad_s, 0.0])

    # ------------------------------------------------------------------ receiving
    def poll(self) -> Feedback | None:
        """Read every pending datagram; returns the newest valid feedback (or None)."""
        valid = self.poll_all()
        return valid[-1] if valid else None

    def poll_all(self) -> list[Feedback]:
        """Read every pending datagram; returns the valid feedback messages, oldest first."""
        out: list[Feedback] = []
        while True:
            try:
                data, _ = self.sock.recvfrom(DATAGRAM_SIZE + 64)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP errors surface here on some systems
                break
            fb = self._accept(data)
            if fb is not None:
                out.append(fb)
        return out

    def _accept(self, data: bytes) -> Feedback | None:
        try:
            fb = open_datagram(self.key, data, MsgType.FEEDBACK)
        except AuthenticationError:
            self.counts["forged"] += 1
            return None
        except ProtocolError:
            self.counts["malformed"] += 1
            return None
        assert isinstance(fb, Feedback)
        if fb.session != self.session:
            self.counts["foreign_session"] += 1
            return None
        if fb.seq <= self._fb_seq:
            self.counts["replayed"] += 1
            return None
        self._fb_seq = fb.seq
        self.counts["accepted"] += 1
        self.received += 1
        self.latest = fb
        return fb

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> MasterClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
