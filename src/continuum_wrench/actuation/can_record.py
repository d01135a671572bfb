"""Raw CAN frames for forensics: the frame tap's record, ``/can/rx`` and ``/can/tx``, export.

:class:`CanBackend` can hand every frame it sends or receives to a callback
(``CanBackend(..., on_frame=cb)`` or ``backend.tap_frames(cb)``) as a
:class:`CanFrameRecord`. A recording keeps them as ``can_msgs/msg/Frame``, the message
ros2_socketcan publishes (ros-industrial ``can_msgs``: header, id, is_rtr, is_extended,
is_error, dlc, ``uint8[8] data``), on :data:`RX_TOPIC` and :data:`TX_TOPIC`; the header
stamp is the bus's time of the frame (python-can's receive stamp for rx, the time it was
handed to the bus for tx, both on the system clock) and ``frame_id`` the bus's name.
:func:`export_can` writes such a recording's frames to a Vector ASC or BLF log through
python-can's writers.

The record mapping :func:`encode_frame_message` takes and :func:`decode_frame_message`
gives back follows the topic table's convention (``logging/topics.py``): the stamp travels
beside it, the keys are :data:`FRAME_KEYS`. ``can_msgs/msg/Frame`` has no FD flag and eight
data bytes: an FD frame is recorded as a classic one (this protocol's frames are at most
eight bytes on CAN FD too), a longer payload is refused.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

from continuum_wrench.errors import BadRecordError, InputError, LogFormatError, RecordingError
from continuum_wrench.logging.topics import CanRx, CanTx

__all__ = [
    "CAN_TOPICS",
    "EXPORT_SUFFIXES",
    "FRAME_KEYS",
    "FRAME_MSGDEF",
    "FRAME_SCHEMA",
    "RX_TOPIC",
    "TX_TOPIC",
    "CanExportReport",
    "CanFrameRecord",
    "FrameTap",
    "decode_frame_message",
    "encode_frame_message",
    "export_can",
]

#: Frames the host received.
RX_TOPIC = CanRx.topic
#: Frames the host sent.
TX_TOPIC = CanTx.topic
CAN_TOPICS: tuple[str, str] = (RX_TOPIC, TX_TOPIC)
FRAME_SCHEMA = CanRx.schema_name
#: ``can_msgs/msg/Frame`` with its dependencies, the way ros2 bag embeds a definition
FRAME_MSGDEF = CanRx.msgdef

#: Keys of a frame record (the message's fields; ``frame_id`` is the bus's name).
FRAME_KEYS: tuple[str, ...] = CanRx.record_keys

#: Output formats of :func:`export_can`, by file suffix (python-can writer class names).
EXPORT_SUFFIXES: dict[str, str] = {".asc": "ASCWriter", ".blf": "BLFWriter"}


class CanFrameRecord(NamedTuple):
    """One frame as it was on the bus, in one direction (what the frame tap delivers).

    ``timestamp_ns`` is on the system clock (ns since the epoch): python-can's stamp of a
    received frame, the time a sent frame was handed to the bus. A named tuple: the tap
    builds one per frame in the receive path (about a quarter of a frozen dataclass's cost).
    """

    timestamp_ns: int
    direction: Literal["rx", "tx"]
    arbitration_id: int
    is_extended: bool
    is_error: bool
    is_remote: bool
    dlc: int
    data: bytes
    is_fd: bool = False
    #: the bus's name (``header.frame_id``; ros2_socketcan puts the interface there)
    bus: str = "can"

    @property
    def topic(self) -> str:
        """:data:`RX_TOPIC` or :data:`TX_TOPIC`."""
        return RX_TOPIC if self.direction == "rx" else TX_TOPIC

    def record(self) -> dict[str, Any]:
        """The topic-table record (:data:`FRAME_KEYS`); the stamp is ``timestamp_ns``."""
        return {
            "id": self.arbitration_id,
            "is_rtr": self.is_remote,
            "is_extended": self.is_extended,
            "is_error": self.is_error,
            "dlc": self.dlc,
            "data": self.data,
            "frame_id": self.bus,
        }

    @classmethod
    def from_record(cls, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> CanFrameRecord:
        """The frame a record of ``topic`` (as :func:`decode_frame_message` gives) stands for."""
        if topic not in CAN_TOPICS:
            raise BadRecordError(f"{topic} is not a CAN frame topic ({', '.join(CAN_TOPICS)})")
        m = encode_frame_message(topic, stamp_ns, record)  # validates every key
        return cls(
            timestamp_ns=int(stamp_ns),
            direction="rx" if topic == RX_TOPIC else "tx",
            arbitration_id=m["id"],
            is_extended=m["is_extended"],
            is_error=m["is_error"],
            is_remote=m["is_rtr"],
            dlc=m["dlc"],
            data=bytes(record["data"]),
            bus=m["header"]["frame_id"],
        )

    def to_can_message(self) -> Any:
        """The python-can ``Message`` (``is_rx`` from the direction, time in seconds)."""
        import can

        return can.Message(
            timestamp=self.timestamp_ns / 1e9,
            arbitration_id=self.arbitration_id,
            is_extended_id=self.is_extended,
            is_remote_frame=self.is_remote,
            is_error_frame=self.is_error,
            dlc=self.dlc,
            data=b"" if self.is_remote else self.data,
            is_fd=self.is_fd,
            is_rx=self.direction == "rx",
        )


#: The frame tap's callback: called on the event loop's thread for every frame, must not
#: block (hand the record to a queue or a sink) and should not raise (it runs inside the
#: backend's receive and send paths).
FrameTap = Callable[[CanFrameRecord], None]


def _frame_class(topic: str) -> type[CanRx] | type[CanTx]:
    if topic == RX_TOPIC:
        return CanRx
    if topic == TX_TOPIC:
        return CanTx
    raise BadRecordError(f"{topic} is not a CAN frame topic ({', '.join(CAN_TOPICS)})")


def encode_frame_message(topic: str, stamp_ns: int, record: Mapping[str, Any]) -> dict[str, Any]:
    """The ``can_msgs/msg/Frame`` dict of a frame record (the topic table's codec,
    :class:`~continuum_wrench.logging.topics.CanRx`): BadRecordError names what is wrong."""
    cls = _frame_class(topic)
    return cls.message(stamp_ns, cls.coerce(record))


def decode_frame_message(m: Any) -> dict[str, Any]:
    """The frame record of a decoded ``can_msgs/msg/Frame`` (data cut to ``dlc`` bytes)."""
    return dict(CanRx.from_message(m))


#: frames are written in log-time order within this many (the file is in publish order)
_REORDER_WINDOW = 4096


def _unpack(item: tuple[int, int, str, Any]) -> tuple[int, str, Any]:
    stamp, _n, topic, record = item
    return stamp, topic, record


@dataclass(frozen=True)
class CanExportReport:
    """What :func:`export_can` wrote."""

    in_path: Path
    out_path: Path
    rx_frames: int
    tx_frames: int
    first_stamp_ns: int
    last_stamp_ns: int

    def as_dict(self) -> dict[str, Any]:
        return {
            "in_path": str(self.in_path),
            "out_path": str(self.out_path),
            "rx_frames": self.rx_frames,
            "tx_frames": self.tx_frames,
            "first_stamp_ns": self.first_stamp_ns,
            "last_stamp_ns": self.last_stamp_ns,
        }


def export_can(in_path: str | Path, out_path: str | Path) -> CanExportReport:
    """Write the ``/can/rx`` and ``/can/tx`` frames of an MCAP recording to ``out_path``.

    The format follows the suffix (:data:`EXPORT_SUFFIXES`: ``.asc`` Vector ASCII,
    ``.blf`` Vector binary), through python-can's ``ASCWriter`` / ``BLFWriter``: every
    frame with its header stamp, direction (``is_rx``), id, id type, remote and error
    flags, dlc and data, in the file's log-time order. ASC stores times relative to the
    first frame to the microsecond and its start date to the millisecond; BLF keeps
    nanoseconds. Raises InputError for another suffix, RecordingError for a missing input,
    LogFormatError for a file that is not a readable MCAP or holds no CAN frames (then no
    output is left behind).
    """
    src, dst = Path(in_path), Path(out_path)
    suffix = dst.suffix.lower()
    if suffix not in EXPORT_SUFFIXES:
        raise InputError(
            f"{dst}: unknown CAN log format {suffix or '(no suffix)'!r}; "
            f"use one of {', '.join(EXPORT_SUFFIXES)}"
        )
    if not src.is_file():
        raise RecordingError(f"recording not found: {src}")
    import heapq

    import can

    from continuum_wrench.logging.reader import open_recording

    writer_cls = getattr(can, EXPORT_SUFFIXES[suffix])
    writer: Any = None
    counts = {RX_TOPIC: 0, TX_TOPIC: 0}
    first = last = 0
    done = False
    pending: list[tuple[int, int, str, Any]] = []  # a reorder window, by log time

    def write(stamp: int, topic: str, record: Any) -> None:
        nonlocal writer, first, last
        frame = CanFrameRecord.from_record(topic, stamp, record)
        if writer is None:
            writer = writer_cls(dst)
            first = stamp
        writer.on_message_received(frame.to_can_message())
        counts[topic] += 1
        last = stamp

    try:
        # the project's reader: a recording cut short by a crash (the case forensics is
        # for) reads up to its last whole chunk
        with open_recording(src) as rec:
            if not set(rec.counts) & set(CAN_TOPICS):
                raise LogFormatError(
                    f"{src}: no CAN frames ({' or '.join(CAN_TOPICS)}); "
                    "record them with run --record-can"
                )
            n = 0
            for topic, stamp, record in rec.iter(topics=CAN_TOPICS):
                heapq.heappush(pending, (stamp, n, topic, record))
                n += 1
                if len(pending) > _REORDER_WINDOW:
                    write(*_unpack(heapq.heappop(pending)))
            while pending:
                write(*_unpack(heapq.heappop(pending)))
        if writer is None:
            raise LogFormatError(
                f"{src}: no CAN frames ({' or '.join(CAN_TOPICS)}); "
                "record them with run --record-can"
            )
        done = True
    except BadRecordError as exc:
        raise LogFormatError(f"{src}: a malformed CAN frame: {exc}") from exc
    finally:
        if writer is not None:
            writer.stop()
            if not done:
                dst.unlink(missing_ok=True)
    return CanExportReport(src, dst, counts[RX_TOPIC], counts[TX_TOPIC], first, last)
