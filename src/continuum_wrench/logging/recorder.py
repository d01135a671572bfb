"""MCAP recording with ROS 2 (CDR) message encoding: :class:`McapRecorder`, a Sink.

``publish(topic, stamp_ns, record)`` encodes the record with its topic class
(:mod:`continuum_wrench.logging.topics`) and appends it to a chunked, zstd-compressed MCAP
file that Foxglove, the ``mcap`` CLI and ROS 2 bag tools open without this package.
Everything needed to replay the file travels in it (:mod:`continuum_wrench.logging.mcap_format`).
The file is written by foxglove-sdk's MCAP writer (public API), each channel with the
``offered_qos_profiles`` metadata rosbag2 writes.

Crash safety: the file is written unbuffered, and a chunk goes to the OS as soon as it holds
``chunk_size`` bytes or spans ``flush_interval_s`` of log time, so a killed process loses at
most the chunk in progress. A write error (disk full, ...) stops the recorder for good with a
``RecordingStoppedError``; what was written before stays readable (``open_recording`` reads a
file without summary up to its last complete chunk, ``recover`` rebuilds an indexed file).
"""

from __future__ import annotations

import contextlib
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from operator import itemgetter
from pathlib import Path
from typing import Any

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from continuum_wrench.errors import BadRecordError, RecordingError, RecordingStoppedError
from continuum_wrench.logging.background_file import MAX_WRITE_BACKLOG_BYTES, BackgroundFile
from continuum_wrench.logging.cdr_generic import record_encoder
from continuum_wrench.logging.mcap_format import (
    CALIBRATION_ATTACHMENT,
    MAX_CHUNK_SIZE,
    METADATA_NAME,
    ROBOT_CONFIG_ATTACHMENT,
    RecordingInfo,
    channel_metadata,
)
from continuum_wrench.logging.topics import DISPLAY_TOPICS, TOPICS, TopicSpec, spec

__all__ = ["McapRecorder"]


class _File:
    """One open MCAP file of a recording: foxglove-sdk's MCAP writer on a context of its own
    (its channels log to this file only), writing through a :class:`BackgroundFile`."""

    def __init__(
        self,
        path: Path,
        chunk_size: int,
        compression: MCAPCompression | None,
        on_thread_start: Callable[[], None] | None = None,
    ) -> None:
        self.path = path
        self.stream = BackgroundFile(path, on_thread_start)
        self.context = foxglove.Context()
        options = MCAPWriteOptions(
            compression=compression,
            profile="ros2",
            chunk_size=chunk_size,
            compression_threads=0,  # compress in the recording thread, as mcap's writer did
        )
        try:
            self.writer = foxglove.open_mcap(
                self.stream, context=self.context, writer_options=options
            )
        except BaseException:
            self.stream.close()
            raise
        self.channels: dict[str, Callable[..., None]] = {}  # topic -> its channel's log
        self.first_stamp_ns: int | None = None

    def log(self, topic: str, log_time: int, data: bytes) -> None:
        log = self.channels.get(topic)
        if log is None:
            s = spec(topic)
            schema = foxglove.Schema(name=s.schema_name, encoding="ros2msg", data=s.msgdef.encode())
            channel = foxglove.Channel(
                topic,
                schema=schema,
                message_encoding="cdr",
                context=self.context,
                metadata=channel_metadata(s),
            )
            log = self.channels[topic] = channel.log
        log(data, log_time=log_time)

    def flush(self) -> None:
        """Finish the chunk in progress (the writer's errors as OSError)."""
        try:
            self.writer.flush()
        except RuntimeError as exc:  # FoxgloveError
            self.stream.check()
            raise OSError(f"MCAP writer: {exc}") from exc

    def close(self) -> None:
        """Write the summary and close the file (the writer's errors as OSError)."""
        try:
            self.writer.close()
        except RuntimeError as exc:  # FoxgloveError: the file thread's error is the cause
            self.stream.check()
            raise OSError(f"MCAP writer: {exc}") from exc
        finally:
            self.stream.close()


def _reraise(exc: BaseException) -> None:
    raise exc


class McapRecorder:
    """Sink that records the topic table's topics into an MCAP file (ROS 2 encoding).

    Not thread-safe: call it from one thread (``IdleTimeSink`` in the loop, or a
    ``QueuedSink`` worker); its file writes run in a thread of their own. ``rotate_bytes`` /
    ``rotate_s`` start a new self-contained file (``out_0001.mcap``, ``out_0002.mcap``, ...)
    when the current one reaches that size or spans that much log time. ``topics`` limits
    what is recorded (default: every table topic). Display-only topics (``/robot/shape``)
    are skipped and counted. ``on_error`` is called once, from the publishing thread, with
    the ``RecordingStoppedError`` that stopped the recording. ``fast_encode=False`` encodes
    with rosbags' generic CDR encoder instead of the hand-written ones (same bytes).

    The file is written by foxglove-sdk's MCAP writer (public API; benchmarks/
    bench_mcap_writer.py: about 2.5 us per message against 7-8 us for ``mcap``'s
    ``Writer.add_message``). It takes no publish time: a message's ``publish_time`` is its
    ``log_time``, the sample stamp, and the SDK numbers each channel's messages from 1.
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
            self._compression = {"zstd": MCAPCompression.Zstd, "none": None}[compression]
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
        self._topics: dict[str, TopicSpec] = (
            dict(TOPICS) if topics is None else {t: spec(t) for t in topics}
        )
        self._on_error = on_error
        self._fast_encode = fast_encode
        self._on_thread_start = on_thread_start
        self._encoders: dict[str, Callable[[int, Any], bytes]] = {}  # by topic
        #: topic -> (class, encoder, the channel's log, the file): the per-sample path
        self._fast: dict[str, tuple[TopicSpec, Callable[[int, Any], bytes], Any, Any]] = {}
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

    def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        """Encode and append one record (BadRecordError/UnknownTopicError leave the file fine).

        ``record`` is the topic's record (``WrenchEstimate`` on ``WrenchEstimate.topic``,
        ...) or a mapping with its keys."""
        hit = self._fast.get(topic)
        if hit is None or type(stamp_ns) is not int or hit[3].failing:
            self._publish(topic, stamp_ns, record)
            return
        # the per-sample path: a topic already written to this file, not rotating, no error
        cls, encode, log, stream = hit
        try:
            data = encode(stamp_ns, record if type(record) is cls else cls.coerce(record))
        except BadRecordError:
            raise
        except Exception as exc:
            self._bad_records += 1
            raise BadRecordError(f"record for {topic} does not encode: {exc}") from exc
        try:
            log(data, log_time=stamp_ns)
        except OSError as exc:
            self._guard(_reraise, exc)
        self._counts[topic] += 1
        writes = stream.writes
        if writes != self._chunk_writes:  # the writer just emitted a chunk
            self._chunk_writes = writes
            self._chunk_t0 = None
        elif self._chunk_t0 is None:
            self._chunk_t0 = stamp_ns
        elif stamp_ns - self._chunk_t0 >= self._flush_ns:
            self._guard(self._flush_chunk)

    def _publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        """``publish`` with every check (the first record of a topic in a file, rotation,
        an error seen)."""
        if self._failed is not None:
            raise self._failed
        if self._closed:
            raise RecordingError(f"recorder for {self._base} is closed")
        f = self._file
        if f is not None and f.stream.error is not None:  # seen now, not at the next chunk
            self._guard(f.stream.check)
        cls = self._topics.get(topic)
        if cls is None:
            if topic in DISPLAY_TOPICS or topic in TOPICS:
                self._skipped[topic] += 1
                return
            spec(topic)  # raises UnknownTopicError
            return
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int):
            raise BadRecordError(f"stamp_ns must be an int (ns), got {stamp_ns!r}")
        r = record if type(record) is cls else cls.coerce(record)
        encode = self._encoders.get(topic) or self._encoder(cls)
        try:
            data = encode(stamp_ns, r)
        except BadRecordError:  # a value the topic refuses: the record is not counted
            raise
        except Exception as exc:  # the CDR encoder raises plain errors on bad values
            self._bad_records += 1
            raise BadRecordError(f"record for {topic} does not encode: {exc}") from exc
        self._guard(self._write, topic, stamp_ns, data)
        f = self._file
        if not self._rotating and f is not None and self._failed is None:
            self._fast[topic] = (cls, encode, f.channels[topic], f.stream)

    def _flush_chunk(self) -> None:
        f = self._file
        assert f is not None
        f.flush()
        self._chunk_writes = f.stream.writes
        self._chunk_t0 = None

    def write_encoded(self, messages: Iterable[tuple[str, int, bytes]]) -> None:
        """Append messages already encoded, ``(topic, stamp_ns, CDR bytes)`` in order: bytes
        this package's encoders made for the topic's record (``cdr_pack``, or
        ``logging.columns.encode_columns`` for many at once; replay ``--out``). They are not
        decoded or checked again; topics not recorded are skipped and counted."""
        if self._failed is not None:
            raise self._failed
        if self._closed:
            raise RecordingError(f"recorder for {self._base} is closed")
        self._guard(self._write_all, messages)

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Write one more MCAP metadata record ``name`` (values as strings) into the open
        file: what is known only at the end of a run (the sample clock's quality)."""
        if not name or name == METADATA_NAME:
            raise BadRecordError(f"metadata name {name!r} is empty or the recorder's own")
        if self._closed or self._failed is not None or self._file is None:
            raise RecordingError(f"recorder for {self._base} is closed or failed")
        text = {str(k): str(v) for k, v in values.items()}
        self._guard(self._file.writer.write_metadata, name, text)

    def wait_written(self, timeout_s: float | None = 5.0) -> None:
        """Block until the file thread has handed every finished chunk to the OS."""
        if self._failed is None and not self._closed and self._file is not None:
            self._guard(self._file.stream.drain, timeout_s)

    def flush(self) -> None:
        """Finish the chunk in progress and hand it to the file thread."""
        if self._failed is None and not self._closed and self._file is not None:
            self._guard(self._file.flush)
            self._chunk_t0 = None

    def close(self) -> None:
        """Write the summary and close the file (idempotent; a failed recorder just closes)."""
        if self._closed:
            return
        self._closed = True
        self._fast.clear()
        if self._file is not None and self._failed is None:
            self._guard(self._finish_file)
        elif self._file is not None:
            self._file.stream.close()

    def stats(self) -> dict[str, Any]:
        """Counts per topic, bytes written, files, and the stopping error if any."""
        current = self._file.stream.size if self._file is not None else 0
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
            self._fast.clear()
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
        f.writer.write_metadata(METADATA_NAME, self._meta)
        now = time.time_ns()
        attachments = []
        if self._info.robot_config_toml:
            data = self._info.robot_config_toml.encode()
            attachments.append((ROBOT_CONFIG_ATTACHMENT, "application/toml", data))
        if self._info.calibration_toml:
            data = self._info.calibration_toml.encode()
            attachments.append((CALIBRATION_ATTACHMENT, "application/toml", data))
        attachments += [(n, "application/octet-stream", d) for n, d in self._extra.items()]
        for name, media_type, data in attachments:
            f.writer.attach(
                log_time=now, create_time=now, name=name, media_type=media_type, data=data
            )
        self._chunk_t0 = None
        self._chunk_writes = f.stream.writes
        self._fast.clear()

    def _finish_file(self) -> None:
        assert self._file is not None
        self._file.close()
        self._bytes_closed += self._file.stream.size
        self._unwritten_closed += self._file.stream.unwritten

    def _encoder(self, s: TopicSpec) -> Callable[[int, Any], bytes]:
        """``(stamp_ns, record) -> CDR bytes`` for a topic: its class's hand-written
        ``cdr_pack``, or the class's message dict through rosbags' generic encoder
        (``fast_encode=False``, or a class without one); the same bytes either way."""
        enc = self._encoders.get(s.topic)
        if enc is None:
            enc = record_encoder(s, self._fast_encode)
            self._encoders[s.topic] = enc
        return enc

    def _write_all(self, messages: Iterable[tuple[str, int, bytes]]) -> None:
        topics, write = self._topics, self._write
        logs: dict[str, Callable[..., None]] = {}
        items = messages if isinstance(messages, list) else list(messages)
        done = 0  # messages handled (written or skipped)
        slow: Counter[str] = Counter()  # of those, not through the fast lane
        try:
            f = self._file
            assert f is not None
            stream, flush_ns = f.stream, self._flush_ns
            seen, t0 = self._chunk_writes, self._chunk_t0
            for topic, stamp_ns, data in items:
                log = logs.get(topic)
                if log is not None:  # a topic written before, not rotating
                    log(data, log_time=stamp_ns)
                    done += 1
                    # a chunk spans at most flush_interval_s of log time (as ``_write``)
                    if stream.writes != seen:
                        seen, t0 = stream.writes, None
                    elif t0 is None:
                        t0 = stamp_ns
                    elif stamp_ns - t0 >= flush_ns:
                        f.flush()
                        seen, t0 = stream.writes, None
                    continue
                self._chunk_writes, self._chunk_t0 = seen, t0
                if topic in topics:
                    write(topic, stamp_ns, data)  # counts it
                    if not self._rotating:
                        logs[topic] = f.channels[topic]
                else:
                    spec(topic)  # UnknownTopicError for a topic of no table
                    self._skipped[topic] += 1
                slow[topic] += 1
                done += 1
                f = self._file
                assert f is not None
                stream, seen, t0 = f.stream, self._chunk_writes, self._chunk_t0
            self._chunk_writes, self._chunk_t0 = seen, t0
        finally:  # the fast lane's messages, counted per topic at once
            fast = Counter(map(itemgetter(0), items[:done] if done < len(items) else items))
            fast.subtract(slow)
            self._counts.update(+fast)

    def _write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        f = self._file
        assert f is not None
        if self._rotating and f.first_stamp_ns is not None:
            too_big = self._rotate_bytes is not None and f.stream.size >= self._rotate_bytes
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
        f.log(topic, stamp_ns, data)
        self._counts[topic] += 1
        if f.stream.writes != self._chunk_writes:  # the writer just emitted a chunk
            self._chunk_writes = f.stream.writes
            self._chunk_t0 = None
        elif self._chunk_t0 is None:
            self._chunk_t0 = stamp_ns
        elif stamp_ns - self._chunk_t0 >= self._flush_ns:
            f.flush()
            self._chunk_writes = f.stream.writes
            self._chunk_t0 = None
