"""Reading a recording back: :func:`open_recording`, :class:`Recording`, :func:`recording_files`.

``open_recording`` reads a file back: metadata, per-topic counts, and ``iter(topics=...)``
yielding ``(topic, log_time_ns, record)`` with the topic's typed record
(:mod:`continuum_wrench.logging.topics`), as it was published. A file without summary
(killed writer, full disk) is read up to its last complete chunk. Any malformed input is a
``LogFormatError`` naming the problem.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import struct
import warnings
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Metadata, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding

# mcap_ros2 builds its CDR codecs in _dynamic (its public DecoderFactory uses the same)
from mcap_ros2._dynamic import generate_dynamic

from continuum_wrench.errors import LogFormatError, RecordingError, unreadable
from continuum_wrench.logging.mcap_format import (
    CALIBRATION_ATTACHMENT,
    METADATA_NAME,
    ROBOT_CONFIG_ATTACHMENT,
    RecordingInfo,
)
from continuum_wrench.logging.topics import TOPICS, TopicRecord, TopicSpec, spec

__all__ = ["RawMessage", "Recording", "open_recording", "recording_files"]

_MAGIC = b"\x89MCAP0\r\n"
_MAX_UNCOMPRESSED = 64 * 1024 * 1024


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


class Recording(contextlib.AbstractContextManager["Recording"]):
    """A recorded MCAP file opened for reading (see ``open_recording``)."""

    def __init__(self, path: str | Path, fast_decode: bool = True) -> None:
        self.path = Path(path)
        self.fast_decode = fast_decode
        try:
            self._fh = open(self.path, "rb")
            self._size = os.fstat(self._fh.fileno()).st_size
        except OSError as exc:
            raise RecordingError(unreadable(exc, "recording", self.path)) from exc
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

    def iter(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, TopicRecord]]:
        """Yield ``(topic, log_time_ns, record)`` in file order for the table's topics, the
        record an instance of the topic's class (``WrenchEstimate``, ...).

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

    def __exit__(self, *exc: object) -> None:  # ``with`` closes it (__enter__: the base's)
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

    def _decoder(self, ch: Channel, schema: Schema, s: TopicSpec) -> Callable[[bytes], TopicRecord]:
        """bytes -> record for this channel (the class's hand-written decoder when the
        stored msgdef is the class's own, else the generic one)."""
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
        fields = s.cdr_fields if self.fast_decode else None
        if fields is not None and bytes(schema.data) == s.msgdef.encode():

            def dec(data: bytes) -> TopicRecord:
                return s(*fields(data))

        else:
            generic = self._parse_schema(ch, schema)
            to_record = s.from_message

            def dec(data: bytes) -> TopicRecord:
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
