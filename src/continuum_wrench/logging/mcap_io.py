"""MCAP recording and reading with ROS 2 (CDR) message encoding.

``McapRecorder`` is a Sink: ``publish(topic, stamp_ns, record)`` encodes the record with the
topic table (:mod:`continuum_wrench.logging.topics`) and appends it to a chunked,
zstd-compressed MCAP file that Foxglove, the ``mcap`` CLI and ROS 2 bag tools open without
this package. Everything needed to replay the file travels in it: robot configuration and
calibration TOML as attachments, software version and run parameters as metadata.

Crash safety: the file is written unbuffered, and a chunk goes to the OS as soon as it holds
``chunk_size`` bytes or spans ``flush_interval_s`` of log time, so a killed process loses at
most the chunk in progress. A write error (disk full, ...) stops the recorder for good with a
``RecordingStoppedError``; what was written before stays readable (``open_recording`` reads a
file without summary up to its last complete chunk, ``recover`` rebuilds an indexed file).

``open_recording`` reads a file back: metadata, per-topic counts, and
``iter(topics=...)`` yielding ``(topic, log_time_ns, record)`` with the record keys that
were published. Any malformed input is a ``LogFormatError`` naming the problem.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import struct
import threading
import time
import warnings
import zlib
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, MessageIndex, Metadata, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as _McapWriter

# mcap_ros2 builds its CDR codecs in _dynamic; its public Writer/DecoderFactory use the same
# functions, but hide the chunk flush and the per-schema encoder this recorder needs.
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from continuum_wrench.errors import (
    BadRecordError,
    LogFormatError,
    RecordingError,
    RecordingStoppedError,
)
from continuum_wrench.logging._cdr_fast import FAST_DECODERS, FAST_ENCODERS
from continuum_wrench.logging.topics import DISPLAY_TOPICS, TOPICS, TopicSpec, check_record, spec

__all__ = [
    "CALIBRATION_ATTACHMENT",
    "CLOSE_TIMEOUT_S",
    "FORMAT_TAG",
    "MAX_CHUNK_SIZE",
    "MAX_WRITE_BACKLOG_BYTES",
    "METADATA_NAME",
    "ROBOT_CONFIG_ATTACHMENT",
    "FastMessages",
    "McapRecorder",
    "RawMessage",
    "Recording",
    "RecordingInfo",
    "open_recording",
    "recording_files",
]

#: Name of the MCAP metadata record this package writes.
METADATA_NAME = "continuum_wrench"
#: Format tag in that metadata record (bump when the topic table changes incompatibly).
FORMAT_TAG = "continuum-wrench-mcap/1"
ROBOT_CONFIG_ATTACHMENT = "robot.toml"
CALIBRATION_ATTACHMENT = "calibration.toml"
MAX_CHUNK_SIZE = 256 * 1024
_MAGIC = b"\x89MCAP0\r\n"
_MAX_UNCOMPRESSED = 64 * 1024 * 1024


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("continuum-wrench")
    except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
        return "0.0.0+unknown"


@dataclass(frozen=True)
class RecordingInfo:
    """What a file must carry so that it alone is enough to replay it."""

    robot_config_toml: str = ""
    calibration_toml: str = ""
    software_version: str = field(default_factory=_software_version)
    run_params: Mapping[str, Any] = field(default_factory=dict)

    def metadata_record(self, started_wall_ns: int) -> dict[str, str]:
        try:
            params = json.dumps(dict(self.run_params), sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise BadRecordError(f"run_params must be JSON serialisable: {exc}") from exc
        return {
            "format": FORMAT_TAG,
            "software_version": self.software_version,
            "run_params_json": params,
            "started_wall_ns": str(started_wall_ns),
        }


#: bytes a recorder may have waiting for its file thread before it drops records instead
#: (about half a minute of a 1 kHz recording: a disk that stalls that long is failing)
MAX_WRITE_BACKLOG_BYTES = 16 * 1024 * 1024
#: how long closing a recording waits for a disk that takes no data at all
CLOSE_TIMEOUT_S = 30.0


class _BackgroundFile:
    """A write-only file whose bytes a thread of its own hands to the OS, in order.

    ``write`` queues the bytes and returns at once, so the thread that records (the
    acquisition loop, through ``IdleTimeSink``) never waits for the disk. Short writes are
    retried. The first OS error (ENOSPC, EFBIG, EIO...) stops the thread: nothing after it
    is written, and the next ``write``/``flush``/``close`` raises it. ``backlog`` is the
    number of bytes still waiting.
    """

    def __init__(self, path: Path, on_thread_start: Callable[[], None] | None = None) -> None:
        self._on_thread_start = on_thread_start
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self.writes = 0
        self.backlog = 0
        self.unwritten = 0  # bytes accepted that never reached the file (after an error)
        self._queue: deque[bytes] = deque()
        self._cv = threading.Condition()
        self._error: OSError | None = None
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="mcap-file", daemon=True)
        self._thread.start()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    @property
    def error(self) -> OSError | None:
        """The error that stopped the writes, or None."""
        return self._error

    def write(self, data: bytes) -> int:
        self._raise()
        b = bytes(data)
        with self._cv:
            if self._error is None:  # else stopped meanwhile: counted in ``unwritten``
                self._queue.append(b)
                self.backlog += len(b)
                self._cv.notify()
            else:
                self.unwritten += len(b)
        self._pos += len(b)
        self.writes += 1
        return len(b)

    def _run(self) -> None:
        if self._on_thread_start is not None:
            self._on_thread_start()
        fd = self._fd
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait()
                if not self._queue:
                    return
                data = self._queue[0]
            try:
                view = memoryview(data)
                while view:
                    n = os.write(fd, view)
                    view = view[n:]
            except BaseException as exc:
                err = exc if isinstance(exc, OSError) else OSError(f"file thread: {exc!r}")
                with self._cv:
                    self._error = err
                    self.unwritten += self.backlog  # never reaches the disk: reported
                    self._queue.clear()
                    self.backlog = 0
                    self._cv.notify_all()
                return
            with self._cv:
                self._queue.popleft()
                self.backlog -= len(data)
                self._cv.notify_all()

    def tell(self) -> int:
        """Bytes accepted so far (the file's size once the thread has caught up)."""
        return self._pos

    def flush(self) -> None:
        """Raise the error that stopped the writes, if any (the thread writes by itself)."""
        self._raise()

    def drain(self, timeout_s: float | None = None) -> None:
        """Wait until every queued byte has been handed to the OS (or the writes stopped)."""
        with self._cv:
            self._cv.wait_for(lambda: self.backlog == 0 or self._error is not None, timeout_s)
        self._raise()

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Write what is queued, stop the thread and close the file; raises a write error.

        A disk that takes nothing for ``timeout_s`` is an error (ETIMEDOUT): the thread is
        left behind with its file descriptor rather than hang the caller."""
        if self._fd < 0:
            return
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        deadline = time.monotonic() + timeout_s
        last = self.backlog
        while True:
            self._thread.join(0.5)
            if not self._thread.is_alive():
                break
            now = time.monotonic()
            if self.backlog != last:  # still writing: wait on
                last, deadline = self.backlog, now + timeout_s
            elif now >= deadline:
                self._fd = -1
                self._error = self._error or OSError(
                    errno.ETIMEDOUT, f"the disk took no data for {timeout_s:.0f} s"
                )
                self._raise()
        fd, self._fd = self._fd, -1
        os.close(fd)
        self._raise()


_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, seq, log, publish
_MESSAGE_OPCODE = 0x05


class FastMessages:
    """Appends Message records to the writer's open chunk without building records.

    mcap's ``Writer.add_message`` builds a ``Message`` object and writes it field by field
    (about half of the recorder's cost per message). This does the same bookkeeping (file
    statistics, chunk time range, per-channel message index) and packs the record with one
    ``struct.pack``; the bytes are identical (a test writes a file both ways). It reaches
    into the writer's private state, so :meth:`attach` checks that state is the one it
    knows and returns None (the public path is used) for an mcap that differs.
    """

    def __init__(self, writer: Any, stats: Any, chunk: Any, finalize: Callable[[], None]):
        self.writer = writer
        self.stats = stats
        self.chunk = chunk
        self.finalize = finalize

    @staticmethod
    def attach(writer: Any) -> FastMessages | None:
        stats = getattr(writer, "_Writer__statistics", None)
        chunk = getattr(writer, "_Writer__chunk_builder", None)
        finalize = getattr(writer, "_Writer__maybe_finalize_chunk", None)
        rw = getattr(chunk, "record_writer", None)
        needed = (
            hasattr(stats, "channel_message_counts")
            and hasattr(stats, "message_count")
            and hasattr(chunk, "message_indices")
            and hasattr(chunk, "num_messages")
            and isinstance(getattr(rw, "_buffer", None), io.BytesIO)
            and callable(finalize)
        )
        return FastMessages(writer, stats, chunk, finalize) if needed else None

    def add(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        st, cb = self.stats, self.chunk
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(
            _MESSAGE_HEADER.pack(
                _MESSAGE_OPCODE, 22 + len(data), channel_id, sequence, log_time, log_time
            )
        )
        buf.write(data)
        self.finalize()


class _File:
    """One open MCAP file of a recording."""

    def __init__(
        self,
        path: Path,
        chunk_size: int,
        compression: CompressionType,
        on_thread_start: Callable[[], None] | None = None,
    ) -> None:
        self.path = path
        self.stream = _BackgroundFile(path, on_thread_start)
        self.writer = _McapWriter(self.stream, chunk_size=chunk_size, compression=compression)
        self._fast = FastMessages.attach(self.writer)
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.first_stamp_ns: int | None = None

    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        """``Writer.add_message`` with publish time = log time, through the fast path."""
        if self._fast is not None:
            self._fast.add(channel_id, log_time, data, sequence)
        else:
            self.writer.add_message(channel_id, log_time, data, log_time, sequence)


class McapRecorder:
    """Sink that records the topic table's topics into an MCAP file (ROS 2 encoding).

    Not thread-safe: call it from one thread (``IdleTimeSink`` in the loop, or a
    ``QueuedSink`` worker); its file writes run in a thread of their own. ``rotate_bytes`` /
    ``rotate_s`` start a new self-contained file (``out_0001.mcap``, ``out_0002.mcap``, ...)
    when the current one reaches that size or spans that much log time. ``topics`` limits
    what is recorded (default: every table topic). Display-only topics (``/robot/shape``)
    are skipped and counted. ``on_error`` is called once, from the publishing thread, with
    the ``RecordingStoppedError`` that stopped the recording. ``fast_encode=False`` encodes
    with mcap_ros2's generic CDR encoder instead of the hand-written ones (same bytes).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: RecordingInfo | None = None,
        attachments: Mapping[str, bytes | str] | None = None,
        *,
        chunk_size: int = 128 * 1024,
        flush_interval_s: float = 0.5,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        compression: str = "zstd",
        topics: Iterable[str] | None = None,
        on_error: Callable[[RecordingStoppedError], None] | None = None,
        fast_encode: bool = True,
        on_thread_start: Callable[[], None] | None = None,
    ) -> None:
        if not 1024 <= chunk_size <= MAX_CHUNK_SIZE:
            raise BadRecordError(f"chunk_size must be in [1 KiB, 256 KiB], got {chunk_size}")
        if not flush_interval_s > 0:
            raise BadRecordError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        if rotate_bytes is not None and rotate_bytes < 64 * 1024:
            raise BadRecordError(f"rotate_bytes must be >= 64 KiB, got {rotate_bytes}")
        if rotate_s is not None and not rotate_s > 0:
            raise BadRecordError(f"rotate_s must be > 0, got {rotate_s}")
        try:
            self._compression = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[
                compression
            ]
        except KeyError:
            msg = f"compression must be 'zstd' or 'none', got {compression!r}"
            raise BadRecordError(msg) from None
        self._base = Path(path)
        self._info = metadata if metadata is not None else RecordingInfo()
        self._extra = {
            k: (v.encode() if isinstance(v, str) else bytes(v))
            for k, v in (attachments or {}).items()
        }
        self._meta = self._info.metadata_record(time.time_ns())
        self._chunk_size = chunk_size
        self._flush_ns = int(flush_interval_s * 1e9)
        self._rotate_bytes = rotate_bytes
        self._rotate_ns = int(rotate_s * 1e9) if rotate_s is not None else None
        self._rotating = rotate_bytes is not None or rotate_s is not None
        self._topics = (
            frozenset(TOPICS) if topics is None else frozenset(spec(t).topic for t in topics)
        )
        self._on_error = on_error
        self._fast_encode = fast_encode
        self._on_thread_start = on_thread_start
        self._encoders: dict[str, Callable[[Any], bytes]] = {}
        self._counts: Counter[str] = Counter()
        self._skipped: Counter[str] = Counter()
        self._bad_records = 0
        self._paths: list[Path] = []
        self._bytes_closed = 0
        self._unwritten_closed = 0
        self._failed: RecordingStoppedError | None = None
        self._closed = False
        self._chunk_t0: int | None = None
        self._chunk_writes = 0
        self._file: _File | None = None
        self._guard(self._open_next)

    # -- public -----------------------------------------------------------------------------

    @property
    def paths(self) -> list[Path]:
        """Every file written so far (one unless rotating)."""
        return list(self._paths)

    @property
    def congested(self) -> bool:
        """True while more than MAX_WRITE_BACKLOG_BYTES wait for the disk (drop, don't queue)."""
        f = self._file
        return f is not None and f.stream.backlog > MAX_WRITE_BACKLOG_BYTES

    @property
    def failed(self) -> RecordingStoppedError | None:
        """The error that stopped the recording, or None."""
        return self._failed

    def publish(self, topic: str, stamp_ns: int, record: Mapping[str, Any]) -> None:
        """Encode and append one record (BadRecordError/UnknownTopicError leave the file fine)."""
        if self._failed is not None:
            raise self._failed
        if self._closed:
            raise RecordingError(f"recorder for {self._base} is closed")
        f = self._file
        if f is not None and f.stream.error is not None:  # seen now, not at the next chunk
            self._guard(f.stream.flush)
        if topic not in self._topics:
            if topic in DISPLAY_TOPICS or topic in TOPICS:
                self._skipped[topic] += 1
                return
            spec(topic)  # raises UnknownTopicError
        msg = check_record(topic, stamp_ns, record)
        encoder = self._encoder(spec(topic))
        try:
            data = encoder(msg)
        except Exception as exc:  # the CDR encoder raises plain errors on bad values
            self._bad_records += 1
            raise BadRecordError(f"record for {topic} does not encode: {exc}") from exc
        self._guard(self._write, topic, stamp_ns, data)

    def wait_written(self, timeout_s: float | None = 5.0) -> None:
        """Block until the file thread has handed every finished chunk to the OS."""
        if self._failed is None and not self._closed and self._file is not None:
            self._guard(self._file.stream.drain, timeout_s)

    def flush(self) -> None:
        """Finish the chunk in progress and hand it to the file thread."""
        if self._failed is None and not self._closed and self._file is not None:
            self._guard(self._file.writer.flush)
            self._chunk_t0 = None

    def close(self) -> None:
        """Write the summary and close the file (idempotent; a failed recorder just closes)."""
        if self._closed:
            return
        self._closed = True
        if self._file is not None and self._failed is None:
            self._guard(self._finish_file)
        elif self._file is not None:
            self._file.stream.close()

    def stats(self) -> dict[str, Any]:
        """Counts per topic, bytes written, files, and the stopping error if any."""
        current = self._file.stream.tell() if self._file is not None else 0
        return {
            "messages": dict(self._counts),
            "skipped": dict(self._skipped),
            "bad_records": self._bad_records,
            "bytes": self._bytes_closed + current,
            # accepted but never on disk: what the file thread held when a write failed
            "unwritten_bytes": self._unwritten_closed
            + (self._file.stream.unwritten if self._file is not None else 0),
            "files": [str(p) for p in self._paths],
            "failed": str(self._failed) if self._failed is not None else None,
        }

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------

    def _guard(self, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except OSError as exc:
            path = self._file.path if self._file is not None else self._base
            reason = exc.strerror or str(exc)
            err = RecordingStoppedError(
                f"recording to {path} stopped: {reason} (errno {exc.errno}); "
                f"data written before stays readable ('continuum-wrench recover')"
            )
            err.__cause__ = exc
            self._failed = err
            if self._file is not None:
                with contextlib.suppress(OSError):  # the file is already failing
                    self._file.stream.close()
            if self._on_error is not None:
                self._on_error(err)
            raise err from exc

    def _next_path(self) -> Path:
        if not self._rotating:
            return self._base
        n = len(self._paths) + 1
        return self._base.with_name(f"{self._base.stem}_{n:04d}{self._base.suffix}")

    def _open_next(self) -> None:
        path = self._next_path()
        f = _File(path, self._chunk_size, self._compression, self._on_thread_start)
        self._file = f
        self._paths.append(path)
        f.writer.start(profile="ros2", library=f"continuum-wrench {self._info.software_version}")
        f.writer.add_metadata(METADATA_NAME, self._meta)
        now = time.time_ns()
        if self._info.robot_config_toml:
            data = self._info.robot_config_toml.encode()
            f.writer.add_attachment(now, now, ROBOT_CONFIG_ATTACHMENT, "application/toml", data)
        if self._info.calibration_toml:
            data = self._info.calibration_toml.encode()
            f.writer.add_attachment(now, now, CALIBRATION_ATTACHMENT, "application/toml", data)
        for name, data in self._extra.items():
            f.writer.add_attachment(now, now, name, "application/octet-stream", data)
        self._chunk_t0 = None
        self._chunk_writes = f.stream.writes

    def _finish_file(self) -> None:
        assert self._file is not None
        self._file.writer.finish()
        self._bytes_closed += self._file.stream.tell()
        self._unwritten_closed += self._file.stream.unwritten
        self._file.stream.close()

    def _encoder(self, s: TopicSpec) -> Callable[[Any], bytes]:
        enc = self._encoders.get(s.schema_name)
        if enc is None:
            fast = FAST_ENCODERS.get(s.schema_name) if self._fast_encode else None
            if fast is not None and fast[0] == s.msgdef:
                enc = fast[1]
            else:
                enc = serialize_dynamic(s.schema_name, s.msgdef)[s.schema_name]
            self._encoders[s.schema_name] = enc
        return enc

    def _channel(self, f: _File, topic: str) -> int:
        cid = f.channels.get(topic)
        if cid is None:
            s = spec(topic)
            sid = f.schemas.get(s.schema_name)
            if sid is None:
                sid = f.writer.register_schema(
                    s.schema_name, SchemaEncoding.ROS2, s.msgdef.encode()
                )
                f.schemas[s.schema_name] = sid
            cid = f.writer.register_channel(topic, MessageEncoding.CDR, sid)
            f.channels[topic] = cid
        return cid

    def _write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        f = self._file
        assert f is not None
        if self._rotating and f.first_stamp_ns is not None:
            too_big = self._rotate_bytes is not None and f.stream.tell() >= self._rotate_bytes
            too_long = (
                self._rotate_ns is not None and stamp_ns - f.first_stamp_ns >= self._rotate_ns
            )
            if too_big or too_long:
                self._finish_file()
                self._open_next()
                f = self._file
                assert f is not None
        if f.first_stamp_ns is None:
            f.first_stamp_ns = stamp_ns
        cid = self._channel(f, topic)
        f.add_message(cid, stamp_ns, data, self._counts[topic] & 0xFFFFFFFF)
        self._counts[topic] += 1
        if f.stream.writes != self._chunk_writes:  # the writer just emitted a chunk
            self._chunk_writes = f.stream.writes
            self._chunk_t0 = None
        elif self._chunk_t0 is None:
            self._chunk_t0 = stamp_ns
        elif stamp_ns - self._chunk_t0 >= self._flush_ns:
            f.writer.flush()
            self._chunk_writes = f.stream.writes
            self._chunk_t0 = None


# ------------------------------------------------------------------------------------------
# reading


_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_ATTACHMENT, _OP_STATISTICS, _OP_METADATA, _OP_DATA_END = 0x09, 0x0B, 0x0C, 0x0F
_U8Q = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")


def _parse(cls: Any, body: bytes, what: str, offset: int) -> Any:
    try:
        return cls.read(ReadDataStream(io.BytesIO(body)))
    except Exception as exc:
        raise LogFormatError(f"malformed {what} record at byte {offset}: {exc}") from exc


@dataclass(frozen=True)
class _ChunkRef:
    offset: int
    body_offset: int
    length: int


@dataclass(frozen=True)
class RawMessage:
    """One message as stored: channel and schema records, times and CDR bytes."""

    channel: Channel
    schema: Schema
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


class Recording:
    """A recorded MCAP file opened for reading (see ``open_recording``)."""

    def __init__(self, path: str | Path, fast_decode: bool = True) -> None:
        self.path = Path(path)
        self.fast_decode = fast_decode
        try:
            self._fh = open(self.path, "rb")
            self._size = os.fstat(self._fh.fileno()).st_size
        except FileNotFoundError as exc:
            raise RecordingError(f"recording not found: {self.path}") from exc
        except IsADirectoryError as exc:
            raise RecordingError(f"recording path is a directory: {self.path}") from exc
        except OSError as exc:
            raise RecordingError(f"cannot read recording {self.path}: {exc}") from exc
        self.profile = ""
        self.library = ""
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.complete = False
        self.truncated_at: int | None = None
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunks: list[_ChunkRef] = []
        self._loose: list[tuple[int, int]] = []  # (offset, length) of top-level messages
        self._stat_counts: dict[int, int] | None = None
        self._counts: dict[str, int] | None = None
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        try:
            self._scan()
        except BaseException:
            self._fh.close()
            raise

    # -- public -----------------------------------------------------------------------------

    @property
    def truncated(self) -> bool:
        """True if the file has no footer (killed writer, full disk, cut copy)."""
        return not self.complete

    @property
    def info(self) -> RecordingInfo:
        """Robot config, calibration, software version and run parameters of the file."""
        meta = self.metadata.get(METADATA_NAME, {})
        try:
            params = json.loads(meta.get("run_params_json", "{}"))
        except ValueError as exc:
            raise LogFormatError(f"{self.path}: run_params_json is not valid JSON: {exc}") from exc
        if not isinstance(params, dict):
            raise LogFormatError(f"{self.path}: run_params_json is not a JSON object")
        return RecordingInfo(
            robot_config_toml=self._text(ROBOT_CONFIG_ATTACHMENT),
            calibration_toml=self._text(CALIBRATION_ATTACHMENT),
            software_version=meta.get("software_version", ""),
            run_params=params,
        )

    @property
    def topics(self) -> dict[str, str]:
        """Topic -> schema name of every channel seen in the file."""
        out = {}
        for ch in self._channels.values():
            s = self._schemas.get(ch.schema_id)
            out[ch.topic] = s.name if s is not None else ""
        return out

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic (from the summary, or counted on a file without one)."""
        if self._counts is None:
            if self._stat_counts is not None:
                per_id = self._stat_counts
            else:
                per_id = Counter(m.channel.id for m in self.iter_raw())
            self._counts = {}
            for cid, n in per_id.items():
                ch = self._channels.get(cid)
                if ch is not None and n:
                    self._counts[ch.topic] = self._counts.get(ch.topic, 0) + n
        return dict(self._counts)

    def require(self, topics: Sequence[str]) -> None:
        """LogFormatError unless every topic in ``topics`` has at least one message."""
        counts = self.counts
        missing = [t for t in topics if counts.get(t, 0) == 0]
        if missing:
            raise LogFormatError(f"{self.path}: missing required topics: {', '.join(missing)}")

    def iter(
        self, topics: Iterable[str] | None = None
    ) -> Iterator[tuple[str, int, dict[str, Any]]]:
        """Yield ``(topic, log_time_ns, record)`` in file order for the table's topics.

        Topics the table does not know are skipped; a known topic stored with another schema
        is a LogFormatError.
        """
        wanted = None if topics is None else frozenset(topics)
        if wanted is not None:
            for t in wanted:
                spec(t)
        for m in self.iter_raw(topics=wanted):
            topic = m.channel.topic
            s = TOPICS.get(topic)
            if s is None:
                continue
            decode = self._decoder(m.channel, m.schema, s)
            try:
                record = decode(m.data)
            except Exception as exc:
                raise LogFormatError(
                    f"{self.path}: message on {topic} at log time {m.log_time_ns} does not "
                    f"decode as {m.schema.name}: {exc}"
                ) from exc
            yield topic, m.log_time_ns, record

    def iter_raw(
        self, topics: Iterable[str] | None = None, skip_bad_chunks: bool = False
    ) -> Iterator[RawMessage]:
        """Yield stored messages undecoded, in file order.

        With ``skip_bad_chunks`` a chunk that fails its CRC or decompression is skipped
        (``recover`` uses this) instead of raising LogFormatError.
        """
        wanted = None if topics is None else frozenset(topics)
        self.skipped_chunks = 0
        for kind, ref in self._data_refs():
            if kind == "loose":
                off, length = ref
                body = self._read_at(off, length)
                yield from self._messages_in([(_OP_MESSAGE, off, body)], wanted)
                continue
            try:
                records = self._chunk_records(ref)
            except LogFormatError:
                if not skip_bad_chunks:
                    raise
                self.skipped_chunks += 1
                continue
            yield from self._messages_in(records, wanted)

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------

    def _text(self, name: str) -> str:
        data = self.attachments.get(name, b"")
        try:
            return data.decode()
        except UnicodeDecodeError as exc:
            raise LogFormatError(f"{self.path}: attachment {name} is not UTF-8 text") from exc

    def _read_at(self, offset: int, length: int) -> bytes:
        self._fh.seek(offset)
        data = self._fh.read(length)
        if len(data) != length:
            raise LogFormatError(f"{self.path}: record at byte {offset} is cut short")
        return data

    def _scan(self) -> None:
        fh, size = self._fh, self._size
        magic = fh.read(8)
        if magic != _MAGIC:
            what = "empty file" if not magic else "no MCAP magic at the start"
            raise LogFormatError(f"{self.path} is not an MCAP file ({what})")
        pos = 8
        first = True
        in_summary = False
        while True:
            head = fh.read(9)
            if len(head) < 9:
                self.truncated_at = pos
                return
            opcode, length = _U8Q.unpack(head)
            body_pos = pos + 9
            if length > size - body_pos:
                self.truncated_at = pos
                return
            if first and opcode != _OP_HEADER:
                raise LogFormatError(f"{self.path}: first record is not an MCAP header")
            first = False
            if opcode == _OP_CHUNK:
                self._chunks.append(_ChunkRef(pos, body_pos, length))
                fh.seek(length, os.SEEK_CUR)
            elif opcode == _OP_MESSAGE and not in_summary:
                self._loose.append((body_pos, length))
                fh.seek(length, os.SEEK_CUR)
            else:
                body = fh.read(length)
                self._top_record(opcode, body, pos, in_summary)
                if opcode == _OP_DATA_END:
                    in_summary = True
                if opcode == _OP_FOOTER:
                    tail = fh.read(8)
                    if tail != _MAGIC:
                        raise LogFormatError(f"{self.path}: no MCAP magic after the footer")
                    self.complete = True
                    return
            pos = body_pos + length

    def _top_record(self, opcode: int, body: bytes, pos: int, in_summary: bool) -> None:
        if opcode == _OP_HEADER:
            stream = ReadDataStream(io.BytesIO(body))
            try:
                self.profile = stream.read_prefixed_string()
                self.library = stream.read_prefixed_string()
            except Exception as exc:
                raise LogFormatError(f"{self.path}: malformed header record: {exc}") from exc
        elif opcode == _OP_SCHEMA:
            self._add_schema(_parse(Schema, body, "schema", pos))
        elif opcode == _OP_CHANNEL:
            self._add_channel(_parse(Channel, body, "channel", pos))
        elif opcode == _OP_METADATA and not in_summary:
            meta = _parse(Metadata, body, "metadata", pos)
            self.metadata[meta.name] = dict(meta.metadata)
        elif opcode == _OP_ATTACHMENT and not in_summary:
            if len(body) >= 4:
                (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                if crc != 0 and crc != zlib.crc32(body[:-4]):
                    raise LogFormatError(f"{self.path}: attachment at byte {pos} fails its CRC")
            att = _parse(Attachment, body, "attachment", pos)
            self.attachments[att.name] = bytes(att.data)
        elif opcode == _OP_STATISTICS and in_summary:
            from mcap.records import Statistics

            stats = _parse(Statistics, body, "statistics", pos)
            self._stat_counts = dict(stats.channel_message_counts)

    def _add_schema(self, s: Schema) -> None:
        if s.id == 0:
            raise LogFormatError(f"{self.path}: schema record with reserved id 0")
        self._schemas.setdefault(s.id, s)

    def _add_channel(self, ch: Channel) -> None:
        self._channels.setdefault(ch.id, ch)

    def _data_refs(self) -> Iterator[tuple[str, Any]]:
        loose = iter(self._loose)
        next_loose = next(loose, None)
        for ref in self._chunks:
            while next_loose is not None and next_loose[0] < ref.offset:
                yield "loose", next_loose
                next_loose = next(loose, None)
            yield "chunk", ref
        while next_loose is not None:
            yield "loose", next_loose
            next_loose = next(loose, None)

    def _chunk_records(self, ref: _ChunkRef) -> list[tuple[int, int, bytes]]:
        body = self._read_at(ref.body_offset, ref.length)
        where = f"{self.path}: chunk at byte {ref.offset}"
        try:
            _, _, usize, crc = struct.unpack_from("<QQQI", body, 0)
            (clen,) = struct.unpack_from("<I", body, 28)
            compression = body[32 : 32 + clen].decode()
            (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
        except (struct.error, UnicodeDecodeError) as exc:
            raise LogFormatError(f"{where} has a malformed header: {exc}") from exc
        start = 40 + clen
        if start + rlen > len(body):
            raise LogFormatError(f"{where} claims more data than it holds")
        data = body[start : start + rlen]
        if usize > _MAX_UNCOMPRESSED:
            raise LogFormatError(f"{where} claims {usize} uncompressed bytes (corrupt)")
        if compression == "zstd":
            import zstandard

            try:
                if zstandard.frame_content_size(data) not in (usize, -1):
                    raise LogFormatError(f"{where}: zstd frame size disagrees with the chunk")
                raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            except zstandard.ZstdError as exc:
                raise LogFormatError(f"{where} does not decompress: {exc}") from exc
        elif compression == "lz4":
            try:
                import lz4.frame

                raw = lz4.frame.decompress(data)
            except ImportError as exc:
                raise LogFormatError(f"{where} is lz4-compressed; install lz4") from exc
            except Exception as exc:
                raise LogFormatError(f"{where} does not decompress: {exc}") from exc
        elif compression == "":
            raw = data
        else:
            raise LogFormatError(f"{where} uses unknown compression {compression!r}")
        if len(raw) != usize:
            raise LogFormatError(f"{where} decompresses to {len(raw)} bytes, expected {usize}")
        if crc != 0 and zlib.crc32(raw) != crc:
            raise LogFormatError(f"{where} fails its CRC (corrupted bytes)")
        out: list[tuple[int, int, bytes]] = []
        pos = 0
        n = len(raw)
        while pos < n:
            if pos + 9 > n:
                raise LogFormatError(f"{where}: record header cut short inside the chunk")
            opcode, length = _U8Q.unpack_from(raw, pos)
            pos += 9
            if length > n - pos:
                raise LogFormatError(f"{where}: record overruns the chunk")
            rec = raw[pos : pos + length]
            if opcode == _OP_SCHEMA:
                self._add_schema(_parse(Schema, rec, "schema", ref.offset))
            elif opcode == _OP_CHANNEL:
                self._add_channel(_parse(Channel, rec, "channel", ref.offset))
            elif opcode == _OP_MESSAGE:
                out.append((opcode, ref.offset, rec))
            pos += length
        return out

    def _messages_in(
        self, records: list[tuple[int, int, bytes]], wanted: frozenset[str] | None
    ) -> Iterator[RawMessage]:
        for _, offset, rec in records:
            if len(rec) < _MSG_HEAD.size:
                raise LogFormatError(f"{self.path}: message record near byte {offset} too short")
            cid, seq, log_time, pub_time = _MSG_HEAD.unpack_from(rec, 0)
            ch = self._channels.get(cid)
            if ch is None:
                raise LogFormatError(
                    f"{self.path}: message near byte {offset} on undeclared channel {cid}"
                )
            if wanted is not None and ch.topic not in wanted:
                continue
            schema = self._schemas.get(ch.schema_id)
            if schema is None:
                raise LogFormatError(
                    f"{self.path}: channel {ch.topic} refers to undeclared schema {ch.schema_id}"
                )
            yield RawMessage(ch, schema, log_time, pub_time, seq, rec[_MSG_HEAD.size :])

    def _decoder(
        self, ch: Channel, schema: Schema, s: TopicSpec
    ) -> Callable[[bytes], dict[str, Any]]:
        """bytes -> record for this channel (fast path when the msgdef is ours)."""
        dec = self._decoders.get(ch.id)
        if dec is not None:
            return dec
        if schema.name != s.schema_name:
            raise LogFormatError(
                f"{self.path}: wrong schema on {ch.topic}: {schema.name!r}, "
                f"expected {s.schema_name!r}"
            )
        if ch.message_encoding != MessageEncoding.CDR or schema.encoding != SchemaEncoding.ROS2:
            raise LogFormatError(
                f"{self.path}: {ch.topic} is encoded {ch.message_encoding!r}/"
                f"{schema.encoding!r}, expected cdr/ros2msg"
            )
        fast = FAST_DECODERS.get(ch.topic) if self.fast_decode else None
        if fast is not None and bytes(schema.data) == s.msgdef.encode():
            dec = fast
        else:
            generic = self._parse_schema(ch, schema)
            to_record = s.decode

            def dec(data: bytes) -> dict[str, Any]:
                return to_record(generic(data))

        self._decoders[ch.id] = dec
        return dec

    def _parse_schema(self, ch: Channel, schema: Schema) -> Callable[[bytes], Any]:
        """The dependency's decoder for a stored msgdef; a msgdef that does not parse is a
        LogFormatError, and what the parser prints or warns on the way (mcap_ros2's vendored
        rosidl parser prints ``Error with: ...`` to stderr) goes into that one message
        instead of reaching the user's terminal as a second line."""
        captured = io.StringIO()
        try:
            with contextlib.redirect_stderr(captured), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return generate_dynamic(schema.name, schema.data.decode())[schema.name]
        except Exception as exc:
            said = " ".join(captured.getvalue().split())
            detail = " ".join(f"{type(exc).__name__}: {exc}".split())
            raise LogFormatError(
                f"{self.path}: schema {schema.name!r} of {ch.topic} does not parse: {detail}"
                + (f" (parser said: {said[:200]})" if said else "")
            ) from exc


def open_recording(path: str | Path, require: Sequence[str] = ()) -> Recording:
    """Open an MCAP recording; LogFormatError if malformed or lacking ``require`` topics."""
    rec = Recording(path)
    if require:
        try:
            rec.require(require)
        except BaseException:
            rec.close()
            raise
    return rec


def recording_files(path: str | Path) -> list[Path]:
    """The file itself if it exists, else the rotated set ``stem_0001.suffix``, ... in order."""
    p = Path(path)
    if p.exists():
        return [p]
    return sorted(p.parent.glob(f"{p.stem}_[0-9][0-9][0-9][0-9]{p.suffix}"))
