"""Reading a recording back: :func:`open_recording`, :class:`Recording`, :func:`recording_files`.

``open_recording`` reads a file back: metadata, per-topic counts, and ``iter(topics=...)``
yielding ``(topic, log_time_ns, record)`` with the topic's typed record
(:mod:`continuum_wrench.logging.topics`), as it was published. A file without summary
(killed writer, full disk) is read up to its last complete record. Any malformed input is a
``LogFormatError`` naming the problem.

The file is parsed by the ``mcap`` package's public ``StreamReader`` (records in file
order, chunks emitted whole) and ``breakup_chunk`` (a chunk's records, its CRC checked);
topics this package knows decode with their hand-written CDR decoders, anything else with
mcap_ros2's public ``DecoderFactory``.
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
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_ros2.decoder import DecoderFactory

from continuum_wrench.errors import LogFormatError, RecordingError, unreadable
from continuum_wrench.logging.columns import TopicColumns, _Collector, gather_rows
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
#: a record's opcode and length; a message record's channel id, sequence and log time
_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<BQHIQ")
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_MESSAGE_INDEX = 0x03, 0x04, 0x05, 0x07
#: ``columns`` decodes the chunks this many decompressed bytes at a time (its memory)
GROUP_BYTES = 32 * 1024 * 1024
#: a message index record's opcode, length, channel id and byte length of its entries
_INDEX_HEAD = struct.Struct("<BQHI")


class _Exact:
    """The file for ``StreamReader``: a read that gets fewer bytes than asked for is the
    file's end (``EndOfFile``), so a cut-off record is told from a complete one, and
    ``pos`` is where the last complete record ended."""

    def __init__(self, fh: BinaryIO, start: int = 0) -> None:
        self._fh = fh
        self.pos = start

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        if n > 0 and len(data) < n:
            raise EndOfFile()
        self.pos += len(data)
        return data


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
        self.skipped_chunks = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._stat_counts: dict[int, int] | None = None
        self._counts: dict[str, int] | None = None
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._chunk_offsets: list[int] | None = None  # from the summary's chunk index
        self._chunk_index: list[ChunkIndex] | None = None  # the same, whole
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

    def columns(self, topics: Iterable[str]) -> dict[str, TopicColumns]:
        """The messages of ``topics`` as columns (:mod:`continuum_wrench.logging.columns`):
        per topic its log times, file order and values, read chunk by chunk without a
        Python object per message. Topics without a column layout come as records; a
        topic with no message has empty columns.

        In a file with a summary each chunk's messages of those topics are found through
        its message indexes (the summary's chunk index says where they are), checked
        against the chunk's own records (opcode, channel, log time, length) and the
        summary's counts; a file without one (or whose indexes disagree) is walked record
        by record."""
        wanted = {t: spec(t) for t in topics}
        if self._chunk_index is not None:
            coll = self._collectors(wanted)
            if self._columns_indexed(coll):
                return self._finish(coll)
        coll = self._collectors(wanted)
        self._columns_walked(coll)
        return self._finish(coll)

    def _collectors(self, wanted: dict[str, TopicSpec]) -> dict[str, _Collector]:
        return {t: _Collector(t, cls, self.fast_decode) for t, cls in wanted.items()}

    def _finish(self, coll: dict[str, _Collector]) -> dict[str, TopicColumns]:
        return {t: c.finish(self.path) for t, c in coll.items()}

    def _target(self, coll: dict[str, _Collector], cid: int, offset: int) -> _Collector | None:
        """The collector of channel ``cid``'s topic (None: not wanted); checks its schema."""
        ch = self._channels.get(cid)
        if ch is None:
            raise LogFormatError(
                f"{self.path}: message near byte {offset} on undeclared channel {cid}"
            )
        c = coll.get(ch.topic)
        if c is None:
            return None
        schema = self._schemas.get(ch.schema_id)
        if schema is None:
            raise LogFormatError(
                f"{self.path}: channel {ch.topic} refers to undeclared schema {ch.schema_id}"
            )
        c.decode = self._decoder(ch, schema, c.cls)
        if bytes(schema.data) != c.cls.msgdef.encode():
            c.columnar = False  # another msgdef: decoded record by record
        return c

    def _columns_indexed(self, coll: dict[str, _Collector]) -> bool:
        """Fill ``coll`` through the chunks' message indexes; False (nothing kept) if an
        index is missing or disagrees with the summary's counts."""
        assert self._chunk_index is not None
        wanted = {cid for cid, ch in self._channels.items() if ch.topic in coll}
        targets: dict[int, _Collector] = {}  # those with messages (their schema checked)
        # the chunks with a wanted message, decompressed into one buffer a group at a time
        # (GROUP_BYTES); per channel the messages' places in it (from the indexes), the end
        # of their chunk and its offset in the file
        datas: list[bytes] = []
        base = 0
        found: Counter[int] = Counter()
        parts: dict[int, list[tuple[np.ndarray, int, int, int]]] = {}

        def emit() -> None:
            buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
            for cid, chunks in parts.items():
                if not chunks:
                    continue
                pos = np.concatenate([p + b for p, b, _, _ in chunks])
                ends = np.concatenate([np.full(len(p), e, np.int64) for p, _, e, _ in chunks])
                where = np.concatenate([np.full(len(p), o, np.int64) for p, _, _, o in chunks])
                order = np.concatenate([(o << 26) + p for p, _, _, o in chunks])
                stamps, starts, lens = self._messages_at(buf, pos, ends, cid, where)
                targets[cid].add(buf, stamps, order, starts, lens, where)
                chunks.clear()
            for c in targets.values():
                c.flush(self.path)
            datas.clear()

        for ci in self._chunk_index:
            offset = ci.chunk_start_offset
            mine = [cid for cid in ci.message_index_offsets if cid in wanted]
            if not mine:
                continue
            for cid in mine:
                if cid not in targets:
                    c = self._target(coll, cid, offset)
                    assert c is not None
                    targets[cid] = c
                    parts[cid] = []
            data = self._chunk_data(offset, self._chunk_at(offset))
            index_start = offset + ci.chunk_length
            self._fh.seek(index_start)
            index = self._fh.read(ci.message_index_length)
            for cid in mine:
                at = ci.message_index_offsets[cid] - index_start
                if not 0 <= at <= len(index) - 15:
                    return False
                op, length, ch_id, n_bytes = _INDEX_HEAD.unpack_from(index, at)
                if (
                    op != _OP_MESSAGE_INDEX
                    or length != 6 + n_bytes
                    or ch_id != cid
                    or n_bytes % 16
                    or at + 15 + n_bytes > len(index)
                ):
                    return False
                entries = np.frombuffer(index, dtype="<u8", count=n_bytes // 8, offset=at + 15)
                pos = np.sort(entries.reshape(-1, 2)[:, 1].astype(np.int64))
                parts[cid].append((pos, base, base + len(data), offset))
                found[cid] += len(pos)
            datas.append(data)
            base += len(data)
            if base >= GROUP_BYTES:
                emit()
                base = 0
        if datas:
            emit()
        counts = self._stat_counts or {}
        return all(found[cid] == counts.get(cid, 0) for cid in wanted)

    def _messages_at(
        self, buf: np.ndarray, pos: np.ndarray, ends: np.ndarray, cid: int, where: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Log times, data starts and data lengths of the message records at ``pos`` of
        ``buf`` (the chunks' records; ``ends``: each one's chunk end, ``where``: its chunk's
        offset in the file), each checked to be a message record of channel ``cid``."""
        bad = np.flatnonzero((pos < 0) | (pos + 31 > ends))
        if len(bad) == 0:
            head = gather_rows(buf, pos, 23)
            length = np.ascontiguousarray(head[:, 1:9]).view("<u8")[:, 0].astype(np.int64)
            channel = np.ascontiguousarray(head[:, 9:11]).view("<u2")[:, 0]
            stamps = np.ascontiguousarray(head[:, 15:23]).view("<u8")[:, 0].astype(np.int64)
            bad = np.flatnonzero(
                (head[:, 0] != _OP_MESSAGE)
                | (channel != cid)
                | (length < 22)
                | (length > ends - pos - 9)  # (not pos + 9 + length: no overflow)
            )
        if len(bad) == 0 and np.unique(pos).size != pos.size:
            # message indexes carry no CRC: one that lists a message twice (and so misses
            # another, the counts still agreeing) must not read a sample twice
            first = int(np.flatnonzero(np.diff(np.sort(pos)) == 0)[0])
            bad = np.flatnonzero(pos == np.sort(pos)[first])
        if len(bad):
            raise LogFormatError(
                f"{self.path}: chunk at byte {int(where[bad[0]])}: its message index does not "
                f"point at a message of channel {cid}"
            )
        return stamps, pos + 31, length - 22

    def _chunk_at(self, offset: int) -> Chunk:
        self._fh.seek(offset)
        try:
            reader = StreamReader(
                _Exact(self._fh, offset),  # type: ignore[arg-type]
                skip_magic=True,
                emit_chunks=True,
                record_size_limit=self._size,
            )
            chunk = next(reader.records)
        except Exception as exc:
            raise LogFormatError(f"{self.path}: chunk at byte {offset}: {exc}") from exc
        if not isinstance(chunk, Chunk):
            raise LogFormatError(f"{self.path}: the chunk index points at a {type(chunk).__name__}")
        return chunk

    def _columns_walked(self, coll: dict[str, _Collector]) -> None:
        """Fill ``coll`` by walking every record of the file (no index needed)."""
        by_channel: dict[int, tuple[_Collector, list[int]] | None] = {}
        loose = bytearray()  # messages outside chunks (a file written without chunking)
        loose_entries: dict[int, list[int]] = {}
        pending = 0  # chunk bytes added since the last flush

        def target(cid: int, offset: int) -> tuple[_Collector, list[int]] | None:
            c = self._target(coll, cid, offset)
            hit = by_channel[cid] = None if c is None else (c, [])
            return hit

        records = self._records() if self._chunk_offsets is None else self._indexed_chunks()
        for offset, record in records:
            if isinstance(record, LogFormatError):
                raise record
            if isinstance(record, Chunk):
                data = self._chunk_data(offset, record)
                self._walk(data, offset, by_channel, target)
                buf = np.frombuffer(data, dtype=np.uint8)
                for hit in by_channel.values():
                    if hit is not None and hit[1]:
                        _add_flat(hit[0], buf, hit[1], offset)
                        hit[1].clear()
                pending += len(data)
                if pending >= GROUP_BYTES:
                    for c in coll.values():
                        c.flush(self.path)
                    pending = 0
            elif isinstance(record, Message):
                hit = by_channel.get(record.channel_id, ...)
                if hit is ...:
                    hit = target(record.channel_id, offset)
                if hit is not None:
                    entry = loose_entries.setdefault(record.channel_id, [])
                    entry += (record.log_time, offset << 26, len(loose), len(record.data))
                    loose += record.data
            elif isinstance(record, Footer):
                break
        if loose_entries:
            buf = np.frombuffer(bytes(loose), dtype=np.uint8)
            for cid, entry in loose_entries.items():
                hit = by_channel.get(cid)
                if hit is not None:
                    _add_flat(hit[0], buf, entry, 0)

    def iter_raw(
        self, topics: Iterable[str] | None = None, skip_bad_chunks: bool = False
    ) -> Iterator[RawMessage]:
        """Yield stored messages undecoded, in file order.

        With ``skip_bad_chunks`` a chunk that fails its CRC or decompression is skipped
        (``recover`` uses this) instead of raising LogFormatError.
        """
        wanted = None if topics is None else frozenset(topics)
        self.skipped_chunks = 0
        records = self._records() if self._chunk_offsets is None else self._indexed_chunks()
        for offset, record in records:
            if isinstance(record, LogFormatError):
                if not skip_bad_chunks:
                    raise record
                self.skipped_chunks += 1
                continue
            if isinstance(record, Chunk):
                try:
                    inner = self._chunk_records(offset, record)
                except LogFormatError:
                    if not skip_bad_chunks:
                        raise
                    self.skipped_chunks += 1
                    continue
                for r in inner:
                    if isinstance(r, Message):
                        m = self._raw(offset, r, wanted)
                        if m is not None:
                            yield m
            elif isinstance(record, Message):
                m = self._raw(offset, record, wanted)
                if m is not None:
                    yield m
            elif isinstance(record, Footer):
                return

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

    def _records(self) -> Iterator[tuple[int, Any]]:
        """``(offset, record)`` of every top-level record (chunks whole) in file order, up to
        the last complete one; malformed ones are a LogFormatError."""
        self._fh.seek(0)
        magic = self._fh.read(8)
        if magic != _MAGIC:
            what = "empty file" if not magic else "no MCAP magic at the start"
            raise LogFormatError(f"{self.path} is not an MCAP file ({what})")
        src = _Exact(self._fh, 8)
        reader = StreamReader(
            src,  # type: ignore[arg-type]  # a reader of bytes
            skip_magic=True,
            emit_chunks=True,
            record_size_limit=self._size,
        )
        records = reader.records
        pos = 8
        first = True
        while True:
            try:
                record = next(records)
            except StopIteration:
                # the footer (StreamReader stops there, the magic after it unread)
                tail = self._fh.read(8)
                if tail != _MAGIC:
                    raise LogFormatError(f"{self.path}: no MCAP magic after the footer") from None
                return
            except (EndOfFile, RecordLengthLimitExceeded):
                self.truncated_at = pos
                return
            except LogFormatError:
                raise
            except Exception as exc:
                if self._ends_the_file(pos):
                    # the writer was stopped while finishing its last record: the MCAP
                    # writer fills in a chunk's lengths after its data, so a killed process
                    # can leave the last chunk with placeholders; the file ends before it
                    self.truncated_at = pos
                    return
                raise LogFormatError(f"{self.path}: malformed record at byte {pos}: {exc}") from exc
            if first and not isinstance(record, Header):
                raise LogFormatError(f"{self.path}: first record is not an MCAP header")
            first = False
            yield pos, record
            pos = src.pos
            if isinstance(record, Footer):
                records = iter(())  # the next ``next`` checks the magic after it

    def _indexed_chunks(self) -> Iterator[tuple[int, Chunk | LogFormatError]]:
        """``(offset, chunk)`` of each chunk the summary indexes, read where it says (the
        message indexes between chunks are not parsed); a chunk that does not read is
        given as its LogFormatError (``iter_raw`` raises it or, recovering, skips it)."""
        assert self._chunk_offsets is not None
        for offset in self._chunk_offsets:
            self._fh.seek(offset)
            try:
                reader = StreamReader(
                    _Exact(self._fh, offset),  # type: ignore[arg-type]
                    skip_magic=True,
                    emit_chunks=True,
                    record_size_limit=self._size,
                )
                chunk = next(reader.records)
                if not isinstance(chunk, Chunk):
                    raise ValueError(f"the chunk index points at a {type(chunk).__name__}")
            except Exception as exc:
                yield offset, LogFormatError(f"{self.path}: chunk at byte {offset}: {exc}")
                continue
            yield offset, chunk

    def _check_attachment_crc(self, offset: int) -> None:
        """LogFormatError unless the attachment record at ``offset`` matches its CRC (the
        record's last 4 bytes, over the rest of its body; 0 = none), which mcap's reader
        does not check."""
        self._fh.seek(offset)
        head = self._fh.read(9)
        length = int.from_bytes(head[1:9], "little") if len(head) == 9 else 0
        body = self._fh.read(length) if 4 <= length <= self._size else b""
        if len(body) != length or length < 4:
            raise LogFormatError(f"{self.path}: attachment at byte {offset} is cut short")
        crc = int.from_bytes(body[-4:], "little")
        if crc != 0 and crc != zlib.crc32(body[:-4]):
            raise LogFormatError(f"{self.path}: attachment at byte {offset} fails its CRC")

    def _ends_the_file(self, pos: int) -> bool:
        """True if the record at ``pos`` claims to reach the end of the file (or beyond)."""
        self._fh.seek(pos)
        head = self._fh.read(9)
        if len(head) < 9:
            return True
        length = int.from_bytes(head[1:], "little")
        return pos + 9 + length >= self._size

    def _scan(self) -> None:
        """Schemas, channels, metadata, attachments and counts: from the summary section
        when the file has a usable one, else by reading every record."""
        try:
            if self._scan_indexed():
                return
        except Exception:  # a damaged summary: read the file record by record instead
            pass
        self.profile = self.library = ""
        self.metadata, self.attachments = {}, {}
        self._schemas, self._channels = {}, {}
        self._stat_counts, self._chunk_offsets, self.complete = None, None, False
        self._chunk_index = None
        self._scan_records()

    def _scan_indexed(self) -> bool:
        reader = make_reader(self._fh)
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes or summary.statistics is None:
            return False
        self.profile, self.library = header.profile, header.library
        for sch in summary.schemas.values():
            self._add_schema(sch)
        for ch in summary.channels.values():
            self._add_channel(ch)
        for meta in reader.iter_metadata():
            self.metadata[meta.name] = dict(meta.metadata)
        for att in reader.iter_attachments():
            self.attachments[att.name] = bytes(att.data)
        for index in summary.attachment_indexes:
            self._check_attachment_crc(index.offset)
        self._stat_counts = dict(summary.statistics.channel_message_counts)
        self._chunk_offsets = sorted(ci.chunk_start_offset for ci in summary.chunk_indexes)
        self._chunk_index = sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
        for offset in self._chunk_offsets:
            if not 8 <= offset < self._size:
                raise LogFormatError(f"{self.path}: chunk index points outside the file")
        self.complete = True
        return True

    def _scan_records(self) -> None:
        in_summary = False
        for offset, r in self._records():
            if isinstance(r, Header):
                self.profile, self.library = r.profile, r.library
            elif isinstance(r, Schema):
                self._add_schema(r)
            elif isinstance(r, Channel):
                self._add_channel(r)
            elif isinstance(r, Metadata) and not in_summary:
                self.metadata[r.name] = dict(r.metadata)
            elif isinstance(r, Attachment) and not in_summary:
                self._check_attachment_crc(offset)
                self.attachments[r.name] = bytes(r.data)
            elif isinstance(r, Statistics):
                self._stat_counts = dict(r.channel_message_counts)
            elif isinstance(r, Chunk):
                self._check_chunk(offset, r)
            elif isinstance(r, DataEnd):
                in_summary = True
            elif isinstance(r, Footer):
                self.complete = True

    def _check_chunk(self, offset: int, chunk: Chunk) -> None:
        if chunk.uncompressed_size > _MAX_UNCOMPRESSED:
            raise LogFormatError(
                f"{self.path}: chunk at byte {offset} claims {chunk.uncompressed_size} "
                "uncompressed bytes (corrupt)"
            )

    def _chunk_records(self, offset: int, chunk: Chunk) -> list[Any]:
        """The records of a chunk (its CRC checked); schemas and channels in it are kept."""
        where = f"{self.path}: chunk at byte {offset}"
        self._check_chunk(offset, chunk)
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except Exception as exc:
            what = "fails its CRC" if "CRC" in type(exc).__name__ else "does not decompress"
            raise LogFormatError(f"{where} {what}: {type(exc).__name__}: {exc}") from exc
        for r in records:
            if isinstance(r, Schema):
                self._add_schema(r)
            elif isinstance(r, Channel):
                self._add_channel(r)
        return records

    def _chunk_data(self, offset: int, chunk: Chunk) -> bytes:
        """A chunk's records, decompressed (its CRC checked) by mcap's public
        ``get_chunk_data_stream``."""
        self._check_chunk(offset, chunk)
        try:
            stream, length = get_chunk_data_stream(chunk, validate_crc=True)
            return stream.read(length)
        except Exception as exc:
            what = "fails its CRC" if "CRC" in type(exc).__name__ else "does not decompress"
            raise LogFormatError(
                f"{self.path}: chunk at byte {offset} {what}: {type(exc).__name__}: {exc}"
            ) from exc

    def _walk(
        self,
        data: bytes,
        offset: int,
        by_channel: dict[int, Any],
        target: Callable[[int, int], Any],
    ) -> None:
        """Walk a chunk's records (opcode, uint64 length, body: the MCAP chunk layout):
        each message of a wanted channel adds (log time, order, data start, data length)
        to its channel's list, the order ``offset << 26`` plus its place in the chunk;
        schemas and channels are read by mcap's public record classes."""
        pos, end = 0, len(data)
        unpack, unpack_record = _MESSAGE.unpack_from, _RECORD.unpack_from
        get = by_channel.get
        miss = ...
        base = offset << 26
        while pos < end:
            if end - pos >= 23:
                op, length, cid, _seq, log_time = unpack(data, pos)
            elif end - pos >= 9:
                op, length = unpack_record(data, pos)
                cid = log_time = 0
            else:
                raise LogFormatError(f"{self.path}: chunk at byte {offset} ends inside a record")
            body = pos + 9
            nxt = body + length
            if nxt > end:
                raise LogFormatError(
                    f"{self.path}: chunk at byte {offset}: a record overruns the chunk"
                )
            if op == _OP_MESSAGE:
                if length < 22:
                    raise LogFormatError(
                        f"{self.path}: chunk at byte {offset}: message record of {length} bytes"
                    )
                hit = get(cid, miss)
                if hit is miss:
                    hit = target(cid, offset)
                if hit is not None:
                    hit[1].extend((log_time, base + pos, body + 22, length - 22))
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                stream = ReadDataStream(io.BytesIO(data[body:nxt]))
                try:
                    rec = (Schema if op == _OP_SCHEMA else Channel).read(stream)
                except Exception as exc:
                    raise LogFormatError(
                        f"{self.path}: chunk at byte {offset}: malformed record: {exc}"
                    ) from exc
                if isinstance(rec, Schema):
                    self._add_schema(rec)
                else:
                    self._add_channel(rec)
            pos = nxt

    def _raw(self, offset: int, m: Message, wanted: frozenset[str] | None) -> RawMessage | None:
        ch = self._channels.get(m.channel_id)
        if ch is None:
            raise LogFormatError(
                f"{self.path}: message near byte {offset} on undeclared channel {m.channel_id}"
            )
        if wanted is not None and ch.topic not in wanted:
            return None
        schema = self._schemas.get(ch.schema_id)
        if schema is None:
            raise LogFormatError(
                f"{self.path}: channel {ch.topic} refers to undeclared schema {ch.schema_id}"
            )
        return RawMessage(ch, schema, m.log_time, m.publish_time, m.sequence, bytes(m.data))

    def _add_schema(self, s: Schema) -> None:
        if s.id == 0:
            raise LogFormatError(f"{self.path}: schema record with reserved id 0")
        self._schemas.setdefault(s.id, s)

    def _add_channel(self, ch: Channel) -> None:
        self._channels.setdefault(ch.id, ch)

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
                decoder = DecoderFactory().decoder_for(ch.message_encoding, schema)
        except Exception as exc:
            said = " ".join(captured.getvalue().split())
            detail = " ".join(f"{type(exc).__name__}: {exc}".split())
            raise LogFormatError(
                f"{self.path}: schema {schema.name!r} of {ch.topic} does not parse: {detail}"
                + (f" (parser said: {said[:200]})" if said else "")
            ) from exc
        if decoder is None:
            raise LogFormatError(f"{self.path}: no ROS 2 decoder for {ch.topic}")
        return decoder


def _add_flat(c: _Collector, buf: np.ndarray, entries: list[int], where: int) -> None:
    """Add (log time, order, data start, data length) entries, flat, to a collector."""
    a = np.array(entries, dtype=np.int64).reshape(-1, 4)
    c.add(buf, a[:, 0], a[:, 1], a[:, 2], a[:, 3], where)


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
