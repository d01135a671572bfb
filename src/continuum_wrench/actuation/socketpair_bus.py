"""A python-can bus over one end of a Unix socket pair: a bus only its two processes reach.

The simulated rig with its board in a child process needs a CAN bus that crosses processes.
python-can's ``udp_multicast`` bus does, but it binds ``("", port)`` and joins its group on
every interface: the simulated bus was on the machine's network, and a datagram from another
host was taken as board traffic. This bus is an ``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair
(:func:`socket_pair`): it has no address and no path, so nothing but the two processes that
hold its ends can send to it or read from it, not even another process of the same user.

A datagram carries frames in the layout of Linux SocketCAN (``struct can_frame``, 16 bytes,
or ``struct canfd_frame``, 72 bytes; ``<linux/can.h>``), so the frames are those a SocketCAN
raw socket carries: one frame (what ``send`` writes), or a *bundle* of up to
:data:`MAX_BUNDLE_FRAMES` frames back to back (``send_bundle``: the frames a node puts on the
bus at one instant, as a USB-CAN adapter hands over a transfer of several; the simulated
board sends each tick's frames so). In a bundle each frame's size is its own: 72 bytes where
its ``flags`` byte has ``CANFD_FDF``, else 16; a datagram of exactly 72 bytes is one CAN FD
frame, as before bundles. The receiver reads a bundle in one system call and hands its frames
over one by one, in order. Frames are stamped by the kernel when they are sent
(``SO_TIMESTAMPNS``, on the wall clock, as python-can's socket buses stamp; a bundle's frames
share its stamp). The pair keeps boundaries and order and never loses a frame; a peer that
stops reading fills its 4 MiB buffer (about 10,000 single frames, 2.5 s of the simulated
board's traffic) and then ``send`` times out with :class:`can.CanOperationError`.
A peer that closes its end ends the bus: ``recv`` and ``send`` raise
:class:`can.CanOperationError` with ``error_code`` ``errno.EPIPE``.

Registered with python-can as interface ``socketpair`` (entry point ``can.interface``):
``can.Bus(interface="socketpair", channel=fd)`` with ``fd`` one end of :func:`socket_pair`,
whose ownership passes to the bus.
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
import struct
import sys
import time
from collections import deque
from typing import Any

import can

__all__ = [
    "CANFD_FRAME",
    "CAN_EFF_FLAG",
    "CAN_FRAME",
    "FD_LENGTHS",
    "INTERFACE",
    "MAX_BUNDLE_FRAMES",
    "RawFrame",
    "SocketPairBus",
    "decode_frame",
    "encode_bundle",
    "encode_frame",
    "socket_pair",
    "split_datagram",
]

#: python-can interface name (the ``can.interface`` entry point in pyproject.toml)
INTERFACE = "socketpair"
#: send and receive buffer asked for on each end (capped by the kernel's wmem/rmem_max)
BUFFER_BYTES = 4 * 1024 * 1024

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CANFD_BRS = 0x01
CANFD_ESI = 0x02
CANFD_FDF = 0x04
#: ``struct can_frame`` and ``struct canfd_frame`` (native byte order, as the kernel's)
CAN_FRAME = struct.Struct("=IB3x8s")
CANFD_FRAME = struct.Struct("=IBBxx64s")
#: the payload lengths a CAN FD frame may have (ISO 11898-1 DLC 0..15)
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Linux's SO_TIMESTAMPNS / SCM_TIMESTAMPNS (not exported by the socket module on 3.11)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@ll")
_ANC_BUFSIZE = socket.CMSG_SPACE(_TIMESPEC.size)
#: most frames in one datagram (``send_bundle`` splits longer lists)
MAX_BUNDLE_FRAMES = 64
#: the receive buffer: the longest bundle (a longer datagram is truncated: malformed)
_RX_BYTES = MAX_BUNDLE_FRAMES * 72


def socket_pair() -> tuple[socket.socket, socket.socket]:
    """A connected ``AF_UNIX`` ``SOCK_SEQPACKET`` pair with enlarged buffers (one bus)."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, opt, BUFFER_BYTES)
        _stamp_on_send(s)  # before the first frame: each is stamped when it is sent
    return a, b


def _stamp_on_send(sock: socket.socket) -> None:
    """Ask for kernel stamps (Linux stamps a Unix datagram when it is sent to a socket that
    asks for them; a frame queued before that would be stamped when read)."""
    if sys.platform.startswith("linux"):
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)


def encode_frame(msg: can.Message) -> bytes:
    """The SocketCAN bytes of ``msg`` (``struct can_frame`` or ``struct canfd_frame``)."""
    can_id = msg.arbitration_id
    if msg.is_extended_id:
        can_id = (can_id & CAN_EFF_MASK) | CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    data = bytes(msg.data)
    if msg.is_fd:
        if len(data) not in FD_LENGTHS:
            raise can.CanOperationError(f"a CAN FD frame cannot carry {len(data)} bytes")
        flags = CANFD_FDF | (CANFD_BRS if msg.bitrate_switch else 0)
        flags |= CANFD_ESI if msg.error_state_indicator else 0
        return CANFD_FRAME.pack(can_id, len(data), flags, data)
    if len(data) > 8:
        raise can.CanOperationError(f"a classic CAN frame cannot carry {len(data)} bytes")
    return CAN_FRAME.pack(can_id, len(data), data)


def encode_bundle(frames: list[bytes]) -> list[bytes]:
    """The datagrams that carry these encoded frames (``encode_frame``'s bytes) in order:
    bundles of at most :data:`MAX_BUNDLE_FRAMES` frames. A lone CAN FD frame without
    ``CANFD_FDF`` cannot sit in a bundle (its size would read as 16): it goes alone."""
    out: list[bytes] = []
    run: list[bytes] = []
    for f in frames:
        if len(f) == CANFD_FRAME.size and not f[5] & CANFD_FDF:
            if run:
                out.append(b"".join(run))
                run = []
            out.append(f)
            continue
        run.append(f)
        if len(run) == MAX_BUNDLE_FRAMES:
            out.append(b"".join(run))
            run = []
    if run:
        out.append(b"".join(run))
    return out


def split_datagram(raw: bytes) -> tuple[list[tuple[int, bytes, int, bool]], int]:
    """The frames of one datagram, ``(can_id word, payload, flags, fd)`` each, and how many
    parts of it are no well-formed frame: a datagram that the frames' sizes do not tile
    exactly counts one and gives none (its framing cannot be trusted); otherwise each
    frame that fails :func:`decode_frame`'s checks counts one and is skipped."""
    size = len(raw)
    if size == CAN_FRAME.size or size == CANFD_FRAME.size:
        one = _raw_frame(raw)
        return ([] if one is None else [one]), int(one is None)
    cuts = []
    off = 0
    while off < size:
        if size - off < CAN_FRAME.size:
            return [], 1
        width = CANFD_FRAME.size if raw[off + 5] & CANFD_FDF else CAN_FRAME.size
        cuts.append((off, width))
        off += width
    if off != size or not cuts:
        return [], 1
    frames: list[tuple[int, bytes, int, bool]] = []
    bad = 0
    for off, width in cuts:
        one = _raw_frame(raw[off : off + width])
        if one is None:
            bad += 1
        else:
            frames.append(one)
    return frames, bad


def decode_frame(raw: bytes, timestamp: float, channel: Any = None) -> can.Message | None:
    """The message of one frame's datagram, or None if it is not a well-formed SocketCAN
    frame (a bundle's frames: :func:`split_datagram`)."""
    one = _raw_frame(raw)
    return None if one is None else _message(*one, timestamp, channel)


#: a received frame without its :class:`can.Message`: (the SocketCAN ``can_id`` word with
#: its EFF/RTR/ERR flags, the payload, CAN FD, the receive stamp in ns since the epoch)
RawFrame = tuple[int, bytes, bool, int]


def _raw_frame(raw: bytes) -> tuple[int, bytes, int, bool] | None:
    """``(can_id word, payload, flags, fd)`` of one frame's bytes; None where
    :func:`decode_frame` gives None (the same checks)."""
    if len(raw) == CAN_FRAME.size:
        can_id, length, data = CAN_FRAME.unpack(raw)
        if length > 8:
            return None
        flags, fd = 0, False
    elif len(raw) == CANFD_FRAME.size:
        can_id, length, flags, data = CANFD_FRAME.unpack(raw)
        if length not in FD_LENGTHS:
            return None
        fd = True
    else:
        return None
    if not can_id & CAN_EFF_FLAG and can_id & CAN_EFF_MASK & ~0x7FF:
        return None  # an 11-bit id with bits above it set
    return can_id, data[:length], flags, fd


def _message(can_id: int, data: bytes, flags: int, fd: bool, timestamp: float, channel: Any):
    """The :class:`can.Message` of one checked frame (``_raw_frame``'s parts)."""
    extended = bool(can_id & CAN_EFF_FLAG)
    return can.Message(
        timestamp=timestamp,
        arbitration_id=can_id & (CAN_EFF_MASK if extended else 0x7FF),
        is_extended_id=extended,
        is_remote_frame=bool(can_id & CAN_RTR_FLAG),
        is_error_frame=bool(can_id & CAN_ERR_FLAG),
        is_fd=fd,
        bitrate_switch=bool(flags & CANFD_BRS),
        error_state_indicator=bool(flags & CANFD_ESI),
        dlc=len(data),
        data=data,
        channel=channel,
        check=False,
    )


def _passes(msg: can.Message, filters: can.typechecking.CanFilters) -> bool:
    """python-can's filter rule (``BusABC.set_filters``): some filter's id matches under its
    mask, and its ``extended`` flag, if it has one, matches the frame's."""
    for f in filters:
        if "extended" in f and f["extended"] != msg.is_extended_id:  # type: ignore[typeddict-item]
            continue
        if (msg.arbitration_id ^ f["can_id"]) & f["can_mask"] == 0:
            return True
    return False


class SocketPairBus(can.BusABC):
    """One end of a :func:`socket_pair` as a python-can bus (see the module docstring).

    ``channel`` is the end's file descriptor (an int, or its decimal text); the bus owns it
    from then on and closes it on :meth:`shutdown`. Anything but a connected ``AF_UNIX``
    ``SOCK_SEQPACKET`` socket is refused, so this bus can never be opened on a network
    socket. ``fd`` (bool) says whether the bus may send CAN FD frames. Datagrams that are
    not SocketCAN frames are counted in ``malformed`` and skipped.
    """

    def __init__(
        self,
        channel: Any = None,
        can_filters: can.typechecking.CanFilters | None = None,
        *,
        fd: bool = False,
        receive_own_messages: bool = False,
        **kwargs: object,
    ) -> None:
        if receive_own_messages:
            raise can.CanInterfaceNotImplementedError(
                "a socket pair does not echo a node's own frames"
            )
        try:
            fileno = int(channel)
        except (TypeError, ValueError) as exc:
            raise can.CanInitializationError(
                f"socketpair: channel must be a file descriptor, not {channel!r}"
            ) from exc
        try:
            sock = socket.socket(fileno=fileno)
        except OSError as exc:
            raise can.CanInitializationError(f"socketpair: fd {fileno}: {exc}") from exc
        if sock.family != socket.AF_UNIX or sock.type != socket.SOCK_SEQPACKET:
            sock.detach()  # not ours to close
            raise can.CanInitializationError(
                f"socketpair: fd {fileno} is not an AF_UNIX SOCK_SEQPACKET socket"
            )
        try:
            sock.setblocking(False)
            _stamp_on_send(sock)
            self._sock = sock
            self.fd_enabled = fd
            self.malformed = 0
            self._peer_reset = False
            #: frames read and not yet handed over (a bundle's rest):
            #: (can_id word, payload, flags, fd, stamp s, stamp ns)
            self._rx: deque[tuple[int, bytes, int, bool, float, int]] = deque()
            self.channel_info = f"socketpair fd {fileno}"
            self.channel = fileno
            super().__init__(channel=fileno, can_filters=can_filters, **kwargs)
        except BaseException:
            sock.detach()  # the bus owns the descriptor only once it exists
            raise

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def buffered(self) -> int:
        """Frames read and not yet handed over: the rest of a bundle that a ``max_frames``
        limit (or ``recv``, a frame a call) split. The descriptor does not show them: a
        reader woken by it reads until this is 0 (``CanBackend`` does)."""
        return len(self._rx)

    def _read_datagram(self) -> bool:
        """Read one datagram into the frames waiting to be handed over; False if none was
        waiting. Malformed parts are counted and skipped; the end of the bus and receive
        errors raise :class:`can.CanOperationError`."""
        while True:
            try:
                raw, anc, flags, _addr = self._sock.recvmsg(_RX_BYTES, _ANC_BUFSIZE)
            except BlockingIOError:
                if self._peer_reset:  # the peer is gone and everything it sent was read
                    raise self._gone() from None
                return False
            except ConnectionResetError:
                # the peer closed with frames of ours unread: the kernel reports that once,
                # before the frames the peer sent last; those are still read, then the end
                self._peer_reset = True
                continue
            except OSError as exc:
                raise can.CanOperationError(
                    f"socketpair: receive failed: {exc}", error_code=exc.errno
                ) from exc
            if not raw:
                raise self._gone()
            if flags & socket.MSG_TRUNC:  # longer than any bundle: no datagram of ours
                self.malformed += 1
                return True
            sec = nsec = -1
            for level, kind, data in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack(data[: _TIMESPEC.size])
            frames, bad = split_datagram(raw)
            self.malformed += bad
            if frames:
                if sec < 0:
                    stamp, stamp_ns = time.time(), time.time_ns()
                else:
                    stamp, stamp_ns = sec + nsec * 1e-9, sec * 1_000_000_000 + nsec
                rx = self._rx
                for f in frames:
                    rx.append((*f, stamp, stamp_ns))
            return True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        rx = self._rx
        while not rx:
            if self._read_datagram():
                continue
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            if not self._wait(select.POLLIN, left):
                return None, False
        can_id, data, flags, fd, stamp, _ns = rx.popleft()
        return _message(can_id, data, flags, fd, stamp, self.channel), False

    def recv_waiting(self, into: list[can.Message], max_frames: int) -> None:
        """Append to ``into`` the frames already received that pass the filters, at most
        ``max_frames``, without waiting: what ``recv(0)`` gives frame by frame, without its
        per-frame call chain and debug logging. On an error the frames read before it are
        in ``into``: they came first."""
        stop = len(into) + max_frames
        filters = self.filters
        while len(into) < stop:
            msg, _ = self._recv_internal(0.0)
            if msg is None:
                return
            if not filters or _passes(msg, filters):
                into.append(msg)

    def recv_raw_waiting(self, into: list[RawFrame], max_frames: int) -> int:
        """Append to ``into`` the frames already received, at most ``max_frames``, as
        :data:`RawFrame` tuples, without waiting; returns how many. What
        :meth:`recv_waiting` gives, without a :class:`can.Message` per frame; filters are
        not applied (a caller with filters set uses :meth:`recv_waiting`). Malformed
        datagrams are counted and skipped, errors raised as there, after the frames before
        them were appended."""
        rx, read = self._rx, self._read_datagram
        n = 0
        while n < max_frames:
            if not rx and not read():
                return n
            while rx and n < max_frames:
                can_id, data, _flags, fd, _stamp, stamp_ns = rx.popleft()
                into.append((can_id, data, fd, stamp_ns))
                n += 1
        return n

    @staticmethod
    def _gone() -> can.CanOperationError:
        return can.CanOperationError("socketpair: the peer closed the bus", error_code=errno.EPIPE)

    def _wait(self, events: int, timeout_s: float | None) -> bool:
        poller = select.poll()
        poller.register(self._sock.fileno(), events | select.POLLHUP)
        return bool(poller.poll(None if timeout_s is None else max(0, int(timeout_s * 1e3))))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame; waits up to ``timeout`` s (None: for ever) for buffer space."""
        if msg.is_fd and not self.fd_enabled:
            raise can.CanOperationError("socketpair: CAN FD frame on a classic bus")
        self._send_datagram(encode_frame(msg), timeout)

    def _send_datagram(self, data: bytes, timeout: float | None) -> None:
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            try:
                self._sock.send(data)
                return
            except BlockingIOError:
                left = None if deadline is None else deadline - time.monotonic()
                if (left is not None and left <= 0) or not self._wait(select.POLLOUT, left):
                    raise can.CanOperationError(
                        "socketpair: the peer's receive buffer is full (it stopped reading)",
                        error_code=errno.EAGAIN,
                    ) from None
            except OSError as exc:
                raise can.CanOperationError(
                    f"socketpair: send failed: {exc}", error_code=exc.errno
                ) from exc

    def send_bundle(self, msgs: list[can.Message], timeout: float | None = None) -> None:
        """Send frames that leave at one instant as one datagram (module doc; more than
        :data:`MAX_BUNDLE_FRAMES` as several): one datagram for the sender to write and the
        receiver to read, the same frames in the same order as ``send`` of each."""
        for m in msgs:
            if m.is_fd and not self.fd_enabled:
                raise can.CanOperationError("socketpair: CAN FD frame on a classic bus")
        for data in encode_bundle([encode_frame(m) for m in msgs]):
            self._send_datagram(data, timeout)

    def shutdown(self) -> None:
        super().shutdown()
        with contextlib.suppress(OSError):
            self._sock.close()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []  # a pair is made by its owner, never found
