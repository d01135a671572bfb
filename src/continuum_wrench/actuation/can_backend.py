"""CAN driver: python-can bus + the DBC codec. Raw I/O only; the base does the rest.

An optional frame tap (``on_frame=``, :meth:`CanBackend.tap_frames`) sees every frame in
both directions as a :class:`~continuum_wrench.actuation.can_record.CanFrameRecord`
(forensics: ``/can/rx`` and ``/can/tx``); without one the send and receive paths are the
same as before (one attribute test per batch of frames).
"""

from __future__ import annotations

import asyncio
import contextlib
import select
import time
from collections.abc import Callable
from typing import Any, Literal

import can

from continuum_wrench.actuation.backend import Backend, BackendConfig, ClockNs
from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame
from continuum_wrench.actuation.can_record import CanFrameRecord, FrameTap
from continuum_wrench.actuation.link_budget import LinkBudget, can_budget
from continuum_wrench.actuation.messages import Message
from continuum_wrench.actuation.socketpair_bus import (
    CAN_EFF_FLAG,
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
    RawFrame,
)
from continuum_wrench.errors import BackendUnavailableError, DisconnectedError

__all__ = ["DRAIN_MAX_FRAMES", "CanBackend", "can_message", "frame_record", "wall_offset_ns"]


#: most frames taken from the bus in one loop callback (the rest wait for the next one)
DRAIN_MAX_FRAMES = 256
#: most such takes when the send side found the bus gone (64 x 256 frames: more than the
#: socket pair's 4 MiB buffer holds), so that a bus that goes on receiving cannot keep the
#: heartbeat task there
DRAIN_MAX_BATCHES = 64
#: how long a drain waits for the rest of a sample's frames when its last frame left the
#: group incomplete, s (the board sends them back to back: tens of us apart), and how many
#: such waits one drain makes at most (one per missing frame of a 3-segment sample)
GROUP_WAIT_S = 200e-6
GROUP_WAITS = 4
#: a SocketCAN id word with any of these flags is no frame of our protocol
_NOT_OURS = CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG


def wall_offset_ns() -> int:
    """The system clock minus the monotonic clock, ns: what turns python-can's receive
    stamps (system time) into the host's monotonic clock. Read between two monotonic reads,
    the closer of two tries: a thread preempted between the reads would shift every stamp
    of a batch by the time it was away (a stamp then lay in the future, and was dropped)."""
    best = None
    for _ in range(2):
        m0 = time.monotonic_ns()
        w = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[0]:
            best = (m1 - m0, w - (m0 + m1) // 2)
        if m1 - m0 < 20_000:
            break
    assert best is not None
    return best[1]


def can_message(f: CanFrame) -> can.Message:
    """The python-can message of one of our frames (11-bit id; FD frames switch bit rate)."""
    return can.Message(
        arbitration_id=f.arbitration_id,
        data=f.data,
        is_extended_id=False,
        is_fd=f.is_fd,
        bitrate_switch=f.is_fd,
    )


def frame_record(
    m: can.Message, direction: Literal["rx", "tx"], timestamp_ns: int, bus: str = "can"
) -> CanFrameRecord:
    """The tap's record of one python-can message."""
    return CanFrameRecord(
        timestamp_ns,
        direction,
        m.arbitration_id,
        bool(m.is_extended_id),
        bool(m.is_error_frame),
        bool(m.is_remote_frame),
        int(m.dlc),
        bytes(m.data),
        bool(m.is_fd),
        bus,
    )


class CanBackend(Backend):
    """A rig on a CAN bus (``can://socketcan/can0``, ``can://virtual/<channel>``).

    ``on_frame`` (or :meth:`tap_frames`) is called with every frame sent and received.
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        *,
        bitrate: int = 1_000_000,
        fd: bool = False,
        data_bitrate: int = 5_000_000,
        id_offset: int = 0,
        config: BackendConfig | None = None,
        clock_ns: ClockNs = time.monotonic_ns,
        bus_kwargs: dict[str, Any] | None = None,
        on_frame: FrameTap | None = None,
    ) -> None:
        super().__init__(config, clock_ns=clock_ns)
        self._tap: FrameTap | None = on_frame
        self.interface, self.channel = interface, channel
        self.bitrate, self.fd, self.data_bitrate = bitrate, fd, data_bitrate
        self.codec = CanCodec(self.config.n_segments, id_offset=id_offset, fd=fd)
        self.decoder = CanDecoder(self.codec)
        self.url = f"can://{interface}/{channel}"
        self._bus_kwargs = dict(bus_kwargs or {})
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._reader: can.AsyncBufferedReader | None = None
        self._fd = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._rx_error: DisconnectedError | None = None
        self._wire: list[int | None] | None = None  # of the last _receive's messages
        #: the bus's raw receive (socketpair_bus.recv_raw_waiting), None if it has none
        self._raw_waiting: Callable[[list[RawFrame], int], int] | None = None

    def tap_frames(self, on_frame: FrameTap | None) -> None:
        """Call ``on_frame`` with every frame from now on, both directions (None: stop).

        A received frame carries python-can's receive stamp (the kernel's on a socket bus),
        a sent one the system time it was handed to the bus, both in ns since the epoch.
        Error, remote and foreign frames are passed on too. The callback runs on the event
        loop's thread inside the receive and send paths: it must not block.
        """
        self._tap = on_frame

    @property
    def bus_name(self) -> str:
        """The frames' ``frame_id``: the interface on socketcan (``can0``, as ros2_socketcan),
        else the backend's URL (``sim://``, ``can://virtual/x``)."""
        return self.channel if self.interface == "socketcan" else self.url

    def _tap_rx(self, tap: FrameTap, raw: list[can.Message]) -> None:
        bus = self.bus_name
        for m in raw:
            ts = m.timestamp
            tap(frame_record(m, "rx", round(ts * 1e9) if ts else time.time_ns(), bus))

    def _budget(self) -> LinkBudget:
        return can_budget(
            self.config.rates,  # type: ignore[arg-type]
            bitrate=self.bitrate,
            fd=self.fd,
            data_bitrate=self.data_bitrate if self.fd else None,
        )

    async def _open_link(self) -> None:
        self.decoder = CanDecoder(self.codec)
        self._rx_error = None
        self._raw_waiting = None
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface != "virtual":
            kwargs["bitrate"] = self.bitrate
            if self.fd:
                kwargs.update(fd=True, data_bitrate=self.data_bitrate)
        kwargs.update(self._bus_kwargs)
        try:
            self._bus = can.Bus(**kwargs)
        except (can.CanError, OSError, ImportError, ValueError) as exc:
            hint = (
                f"bring the interface up: sudo ip link set {self.channel} up type can "
                f"bitrate {self.bitrate}"
                if self.interface == "socketcan"
                else f"check that python-can supports interface {self.interface!r} here"
            )
            raise BackendUnavailableError(
                f"{self.url}: cannot open the bus ({exc}); {hint}"
            ) from exc
        self._reader = can.AsyncBufferedReader()
        fd = -1
        with contextlib.suppress(NotImplementedError):
            fd = self._bus.fileno()
        if fd >= 0:
            # a bus with a file descriptor is drained from the loop itself, every frame that
            # is waiting at once (a Notifier hands over one frame per loop iteration)
            self._raw_waiting = getattr(self._bus, "recv_raw_waiting", None)
            loop = asyncio.get_running_loop()
            loop.add_reader(fd, self._drain)
            self._fd, self._loop = fd, loop
        else:
            self._notifier = can.Notifier(
                self._bus, [self._reader], loop=asyncio.get_running_loop()
            )

    def _drain(self) -> int:
        """Take and deliver the frames waiting on the bus (at most DRAIN_MAX_FRAMES);
        returns how many were taken."""
        bus, reader = self._bus, self._reader
        if bus is None or reader is None:
            return 0
        n = self._drain_bus(bus, reader)
        if getattr(bus, "buffered", 0) and self._loop is not None and self._fd >= 0:
            # a bundle split by the limit: its rest is in the bus, not on the descriptor
            self._loop.call_soon(self._drain)
        return n

    def _drain_bus(self, bus: can.BusABC, reader: can.AsyncBufferedReader) -> int:
        if self._tap is None and self._raw_waiting is not None and not bus.filters:
            return self._drain_raw(self._raw_waiting, reader)
        raw: list[can.Message] = []
        # a bus that can hand over everything waiting at once (socketpair_bus) does so
        waiting = getattr(bus, "recv_waiting", None)
        try:
            if waiting is not None:
                waiting(raw, DRAIN_MAX_FRAMES)
            else:
                for _ in range(DRAIN_MAX_FRAMES):
                    m = bus.recv(0)
                    if m is None:
                        break
                    raw.append(m)
        except (can.CanError, OSError) as exc:
            self._stop_reader()
            self._rx_error = DisconnectedError(f"{self.url}: receive failed: {exc}")
            reader.buffer.put_nowait(None)  # wake the receiver, which raises it
        if raw:  # decoded and handled here: no hand-over to the receiver task
            wire = self._new_wire()
            msgs = self._decode(raw, wire)
            self._deliver(msgs, wire)
        return len(raw)

    def _drain_raw(
        self, waiting: Callable[[list[RawFrame], int], int], reader: can.AsyncBufferedReader
    ) -> int:
        """:meth:`_drain` of a bus that hands over its frames as :data:`RawFrame` tuples
        (socketpair_bus, no tap): no :class:`can.Message` per frame."""
        frames: list[RawFrame] = []
        dec = self.decoder
        feed = dec.feed_frame
        wire = self._new_wire()
        out: list[Message] = []
        offset = wall_offset_ns()
        done, waits = 0, 0
        while True:
            try:
                waiting(frames, DRAIN_MAX_FRAMES - len(frames))
            except (can.CanError, OSError) as exc:
                self._stop_reader()
                self._rx_error = DisconnectedError(f"{self.url}: receive failed: {exc}")
                reader.buffer.put_nowait(None)  # wake the receiver, which raises it
                waits = GROUP_WAITS  # no more waiting on this bus
            for i in range(done, len(frames)):
                can_id, data, fd, stamp = frames[i]
                if can_id & _NOT_OURS:  # error, remote and extended frames
                    dec.stats.foreign += 1
                    continue
                got = feed(can_id, data, fd)
                if got:
                    out += got
                    if wire is not None:
                        wire += [stamp - offset] * len(got)
            done = len(frames)
            # a sample's frames leave the board back to back: when the last frame read
            # leaves its group incomplete, the rest is microseconds away. Waiting for it
            # here (bounded; only when no sample waits for the loop) saves the loop a
            # wake-up per frame (an asyncio iteration: about 30 us of CPU on the 2-core VM)
            if (
                waits >= GROUP_WAITS
                or done >= DRAIN_MAX_FRAMES
                or not dec.group_pending
                or self.pending_samples
                or self._fd < 0
                or not select.select((self._fd,), (), (), GROUP_WAIT_S)[0]
            ):
                break
            waits += 1
        if done:
            self._deliver(out, wire)
        return done

    def _drain_receive(self) -> None:
        if self._bus is None or self._reader is None:
            return
        if self._notifier is None:
            # the bus is read from the loop (_drain): take everything it holds now, until it
            # is empty or reports its end
            for _ in range(DRAIN_MAX_BATCHES):
                if self._drain() < DRAIN_MAX_FRAMES or self._rx_error is not None:
                    return
            return
        # the notifier's thread reads the bus: what it has handed over waits in the reader
        q = self._reader.buffer
        raw: list[can.Message] = []
        while not q.empty():
            m = q.get_nowait()
            if m is not None:
                raw.append(m)
        if raw:
            wire = self._new_wire()
            msgs = self._decode(raw, wire)
            self._deliver(msgs, wire)

    def _new_wire(self) -> list[int | None] | None:
        """A list for the receive stamps of a batch, or None when they are not taken (an
        injected clock: the stamps convert to the monotonic clock only)."""
        return [] if self._clock is time.monotonic_ns else None

    def _stop_reader(self) -> None:
        if self._fd >= 0 and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._fd)
        self._fd, self._loop = -1, None

    async def _close_link(self) -> None:
        self._stop_reader()
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    async def _send(self, msg: Message) -> None:
        bus = self._bus
        if bus is None:
            raise DisconnectedError(f"{self.url}: bus is closed")
        tap = self._tap
        frames = self.codec.encode(msg)
        bundle = getattr(bus, "send_bundle", None) if len(frames) > 1 else None
        if bundle is not None:  # the socket pair: a message's frames in one datagram
            ms = [can_message(f) for f in frames]
            t = time.time_ns() if tap is not None else 0
            try:
                bundle(ms, timeout=0.01)
            except can.CanError as exc:
                raise DisconnectedError(f"{self.url}: send failed: {exc}") from exc
            if tap is not None:
                for m in ms:
                    tap(frame_record(m, "tx", t, self.bus_name))
            return
        for f in frames:
            m = can_message(f)
            t = time.time_ns() if tap is not None else 0
            try:
                bus.send(m, timeout=0.01)
            except can.CanError as exc:
                raise DisconnectedError(f"{self.url}: send failed: {exc}") from exc
            if tap is not None:
                tap(frame_record(m, "tx", t, self.bus_name))

    async def _receive(self, timeout_s: float) -> list[Message]:
        reader = self._reader
        if reader is None:
            raise DisconnectedError(f"{self.url}: bus is closed")
        q = reader.buffer
        raw: list[can.Message | None] = []
        if q.empty():
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s):
                    raw.append(await q.get())
        while not q.empty():
            raw.append(q.get_nowait())
        if self._rx_error is not None:
            raise self._rx_error
        self._wire = self._new_wire()
        return self._decode([m for m in raw if m is not None], self._wire)

    def _received_wire_ns(self) -> list[int | None] | None:
        wire, self._wire = self._wire, None
        return wire

    def _decode(
        self, raw: list[can.Message], wire_ns: list[int | None] | None = None
    ) -> list[Message]:
        """Messages completed by these frames; ``wire_ns`` (if not None, see
        :meth:`_new_wire`) gets, per message, the bus's receive time of its last frame on the
        monotonic clock (python-can stamps frames on the wall clock: the kernel's receive time
        on socket buses)."""
        tap = self._tap
        if tap is not None:
            self._tap_rx(tap, raw)
        out: list[Message] = []
        offset = wall_offset_ns()
        for m in raw:
            if m.is_error_frame or m.is_remote_frame or m.is_extended_id:
                self.decoder.stats.foreign += 1
                continue
            got = self.decoder.feed_frame(m.arbitration_id, bytes(m.data), m.is_fd)
            if got:
                out += got
                if wire_ns is not None:
                    wire_ns += [int(m.timestamp * 1e9) - offset if m.timestamp else None] * len(got)
        return out

    def _decoder_errors(self) -> dict[str, int]:
        s = self.decoder.stats
        return {
            "protocol_errors": s.errors,
            "incomplete": s.incomplete,
            "foreign_frames": s.foreign,
        }
