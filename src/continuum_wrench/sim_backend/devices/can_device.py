"""The simulated rig as CAN nodes on a python-can bus.

In-process (``sim://?process=0``) the bus is python-can's virtual bus; with the board in a
child process (the default) it is the board's end of the host's ``AF_UNIX`` socket pair
(python-can interface ``socketpair``, ``actuation.socketpair_bus``), reachable by the two
processes only.

On the socket pair the board writes its frames to the socket itself, in the bus's own
layout (``socketpair_bus.CAN_FRAME``, ``encode_frame``: the same bytes ``send`` writes),
without a ``can.Message`` per frame, and each tick's frames as one bundle (``send_bundle``'s
datagrams, at the tick's end): one datagram a tick, where a frame a datagram made four
(a send each for the board, a receive each for the host). The
encoded frames of a message the board repeats (feedback at rest, status, heartbeats, its
identity) are kept. It reads through the bus.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import threading
from collections.abc import Mapping
from typing import Any

import can

from continuum_wrench.actuation.can_backend import can_message
from continuum_wrench.actuation.can_codec import (
    ID_ACT_SETPOINT,
    ID_HOST_COMMAND,
    ID_HOST_HEARTBEAT,
    ID_SIM_CLOCK,
    CanCodec,
    CanDecoder,
    CanFrame,
)
from continuum_wrench.actuation.messages import LoadCellSample, Message
from continuum_wrench.actuation.socketpair_bus import (
    CAN_FRAME,
    MAX_BUNDLE_FRAMES,
    encode_frame,
)
from continuum_wrench.actuation.socketpair_bus import INTERFACE as SOCKETPAIR
from continuum_wrench.sim_backend.devices.emulator import DeviceEmulator
from continuum_wrench.sim_backend.devices.model import DeviceModel

__all__ = ["CanDeviceEmulator", "wire_bytes"]

#: a bus error that means the host closed its end (socketpair_bus): the board goes quiet
_PEER_GONE = frozenset((errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN))
#: encoded messages kept for repeats (beyond it the store starts again)
ENCODED_CACHE_SIZE = 1024


def wire_bytes(f: CanFrame) -> bytes:
    """The datagram of one frame on the socket pair: what ``SocketPairBus.send`` writes for
    ``can_message(f)`` (``struct can_frame``, or ``struct canfd_frame`` for CAN FD)."""
    if f.is_fd:
        return encode_frame(can_message(f))
    return CAN_FRAME.pack(f.arbitration_id, len(f.data), f.data)


class CanDeviceEmulator(DeviceEmulator):
    """Board + actuator nodes on ``can.Bus(interface=interface, channel=channel)``.

    A corrupted frame on a real bus fails the CAN CRC and is destroyed by an error frame;
    so an injected corruption here means the frame never arrives (counted in
    ``stats.corrupted``), exactly what a host on a real bus would see.
    """

    def __init__(
        self,
        model: DeviceModel,
        channel: str,
        *,
        id_offset: int = 0,
        fd: bool = False,
        interface: str = "virtual",
        bus_kwargs: Mapping[str, Any] | None = None,
        **kwargs: object,
    ) -> None:
        super().__init__(model, **kwargs)  # type: ignore[arg-type]
        self.channel = channel
        self.codec = CanCodec(model.config.n_segments, id_offset=id_offset, fd=fd)
        self.decoder = CanDecoder(self.codec)
        opts: dict[str, Any] = {"receive_own_messages": False}
        opts.update(bus_kwargs or {})
        #: frames the board takes: the host's (the ids are checked here: python-can's
        #: filters would end a ``recv(timeout=0)`` drain at the first other frame)
        self.host_ids = frozenset(
            base + id_offset
            for base in (ID_HOST_COMMAND, ID_HOST_HEARTBEAT, ID_ACT_SETPOINT, ID_SIM_CLOCK)
        )
        self._bus: can.BusABC | None = can.Bus(interface=interface, channel=channel, **opts)
        self._bus_lock = threading.Lock()
        #: the socket pair's end, to write frames to (a second descriptor of the bus's)
        self._sock: socket.socket | None = None
        if interface == SOCKETPAIR:
            self._sock = socket.socket(fileno=os.dup(int(channel)))
        #: message -> its frames and their datagrams (messages other than samples)
        self._encoded: dict[Message, tuple[tuple[CanFrame, bytes], ...]] = {}
        #: the tick's frames for the socket pair, sent as bundles by ``_flush``; per message
        #: queued: the count of frames queued up to its last, and its sample's seq (or None)
        self._tx: list[bytes] = []
        self._tx_msgs: list[tuple[int, int | None]] = []

    def _receive(self, timeout_s: float = 0.0) -> list[Message]:
        bus = self._bus
        out: list[Message] = []
        if bus is None:
            return out
        ids = self.host_ids
        wait = timeout_s
        try:
            while (m := bus.recv(timeout=wait)) is not None:
                wait = 0.0
                if m.is_error_frame or m.is_remote_frame or m.arbitration_id not in ids:
                    continue
                out += self.decoder.feed(CanFrame(m.arbitration_id, bytes(m.data), m.is_fd))
        except can.CanOperationError as exc:
            if exc.error_code not in _PEER_GONE:
                raise
            self._close_transport()  # the host closed the bus: a board with nobody to talk to
        self.stats.decode_errors = self.decoder.stats.errors
        return out

    def _frames(self, msg: Message) -> tuple[tuple[CanFrame, bytes], ...]:
        """The frames of ``msg`` with their datagrams (a repeated message's are kept)."""
        if isinstance(msg, LoadCellSample):  # a new sequence number every tick
            return tuple((f, wire_bytes(f)) for f in self.codec.encode(msg))
        got = self._encoded.get(msg)
        if got is None:
            if len(self._encoded) >= ENCODED_CACHE_SIZE:
                self._encoded.clear()
            got = self._encoded[msg] = tuple((f, wire_bytes(f)) for f in self.codec.encode(msg))
        return got

    def _send(self, msg: Message) -> bool:
        bus, sock = self._bus, self._sock
        if bus is None:
            return False
        ok = True
        frames = self._frames(msg)
        if self.faults.corrupt_byte_rate > 0.0:
            kept = []
            for f, data in frames:
                _, corrupted = self._corrupt(f.data)
                if corrupted:  # destroyed by the bus CRC: never delivered
                    self.stats.corrupted += 1
                    ok = False
                else:
                    kept.append((f, data))
            frames = tuple(kept)
        if sock is not None:  # on the wire at the tick's end (_flush)
            if frames:
                tx = self._tx
                tx += [data for _, data in frames]
                seq = msg.seq if isinstance(msg, LoadCellSample) else None
                self._tx_msgs.append((len(tx), seq))
            return ok
        # a board never waits for its host: a host that stops reading loses frames
        for f, _data in frames:
            try:
                bus.send(can_message(f), timeout=0)
            except can.CanOperationError as exc:
                if exc.error_code in _PEER_GONE:
                    self._close_transport()
                elif exc.error_code != errno.EAGAIN:
                    raise
                self.stats.tx_overruns += 1
                return False
        return ok

    def _flush(self) -> None:
        """The tick's frames on the socket pair, as bundles of at most MAX_BUNDLE_FRAMES (a
        board never waits for its host: a full buffer loses the rest of the tick, each
        message of it counted in ``tx_overruns``)."""
        tx, msgs = self._tx, self._tx_msgs
        if not tx:
            return
        self._tx, self._tx_msgs = [], []
        sock = self._sock
        sent = 0  # frames on the wire
        try:
            while sent < len(tx) and sock is not None:
                part = tx[sent : sent + MAX_BUNDLE_FRAMES]
                sock.send(part[0] if len(part) == 1 else b"".join(part))
                sent += len(part)
        except BlockingIOError:
            pass
        except OSError as exc:  # the socket pair's own errors, as its bus reports them
            if exc.errno not in _PEER_GONE:
                raise can.CanOperationError(
                    f"socketpair: send failed: {exc}", error_code=exc.errno
                ) from exc
            self._close_transport()
        if sent == len(tx):
            return
        lost = [seq for end, seq in msgs if end > sent]
        self.stats.tx_overruns += len(lost)
        if self.sent_samples is not None:
            for seq in lost:
                if seq is not None:
                    self.sent_samples.pop(seq, None)

    def _close_transport(self) -> None:
        with self._bus_lock:
            bus, self._bus = self._bus, None
            sock, self._sock = self._sock, None
            self._tx, self._tx_msgs = [], []
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()
