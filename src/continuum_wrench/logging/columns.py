"""A recording's topics as columns: :class:`TopicColumns` (``Recording.columns``).

Replay reads the raw load cells, the backbone state and the recorded estimates of a whole
recording; decoding them record by record (a Python object per message) is most of a
replay's time. ``Recording.columns(topics)`` decompresses each chunk with ``mcap``'s public
``get_chunk_data_stream`` (its CRC checked), walks its records and gathers each topic's
messages into one array of bytes per chunk; the values are then read with numpy at the
offsets of the topic's fixed CDR layout (``cdr_layout`` of the topic class): every byte of a
message that is not a value or the stamp (CDR header, frame_id, names, sequence lengths,
padding) must equal the first message's, and the message must have its length. A message
that does not is decoded alone by the topic's hand-written decoder (a malformed one is a
``LogFormatError`` naming the topic, its log time and the chunk's byte offset).

Topics without a layout (``/loadcell/tare``, ``/events``, ...) come as records, decoded as
``Recording.iter`` decodes them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import BadRecordError, LogFormatError
from continuum_wrench.logging.topics import TopicRecord, TopicSpec

__all__ = ["NotColumnarError", "TopicColumns", "encode_columns", "gather_rows"]


def gather_rows(buf: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """``buf[s : s + width]`` for each of the ascending ``starts``, as one (m, width) array
    (each row must lie inside ``buf``: the caller has checked it). Runs of evenly spaced
    starts (a chunk's messages of one topic mostly are) are strided views of ``buf``,
    copied once; scattered starts are gathered by index."""
    m = len(starts)
    if m <= 1:
        return np.array([buf[int(s) : int(s) + width] for s in starts], dtype=np.uint8).reshape(
            m, width
        )
    d = np.diff(starts)
    cuts = (np.flatnonzero(d[1:] != d[:-1]) + 1).tolist()
    if len(cuts) > m // 8:
        return buf[starts[:, None] + np.arange(width)]
    pieces = []
    bounds = [0, *cuts, m]
    for a, b in pairwise(bounds):
        if a == b:
            continue
        first = int(starts[a])
        step = int(d[a]) if a < m - 1 else width
        pieces.append(
            np.ndarray((b - a, width), np.uint8, buffer=buf, offset=first, strides=(step, 1))
        )
    return np.concatenate(pieces) if len(pieces) > 1 else pieces[0].copy()


class NotColumnarError(LogFormatError):
    """The topic's messages do not form columns (the number of values or the names change
    from one message to the next): read it record by record (``Recording.iter``)."""


@dataclass
class TopicColumns:
    """One topic's messages: log times, file order and values (one row per message).

    ``values`` maps the record's fields (``counts``, ``position``, ``force_n``, ...) to
    arrays of one row per message (``seq``: one value per message); ``names`` is the
    constant ``name`` of a JointState topic. A topic without a column layout has its
    decoded ``records`` instead (``values`` empty).
    """

    topic: str
    log_time_ns: NDArray[np.int64]
    #: each message's place in the file among every message (ascending in file order)
    order: NDArray[np.int64]
    values: dict[str, np.ndarray] = field(default_factory=dict)
    names: list[str] | None = None
    records: list[TopicRecord] | None = None

    def __len__(self) -> int:
        return len(self.log_time_ns)


@dataclass
class _Block:
    """A topic's messages in a buffer of chunks: the bytes, where each message's data is,
    its log time and its chunk's byte offset in the file (for errors)."""

    buf: np.ndarray  # uint8, decompressed chunks
    starts: np.ndarray  # int64
    lens: np.ndarray  # int64
    stamps: np.ndarray  # int64
    where: int | np.ndarray


@dataclass
class _Layout:
    """A columnar topic's layout, from its first message."""

    template: np.ndarray  # uint8, the first message
    mask: np.ndarray  # bool: the bytes every message must share with it
    wanted: list[tuple[str, int, np.dtype[Any], int]]  # field, offset, dtype, count
    scalar: set[str]
    names: list[str] | None


class _Collector:
    """What ``Recording.columns`` gathers for one topic, decoded a few chunks at a time
    (``flush``: the chunks' bytes are not kept)."""

    def __init__(self, topic: str, cls: TopicSpec, columnar: bool) -> None:
        self.topic = topic
        self.cls = cls
        self.columnar = columnar
        #: the record decoder of the topic's channel (set by the reader)
        self.decode: Callable[[bytes], TopicRecord] | None = None
        self.blocks: list[_Block] = []  # not decoded yet
        self.stamps: list[np.ndarray] = []
        self.orders: list[np.ndarray] = []
        self.parts: list[dict[str, np.ndarray]] = []  # decoded values, block by block
        self.records: list[TopicRecord] = []
        self.layout: _Layout | None = None

    def add(
        self,
        buf: np.ndarray,
        stamps: np.ndarray,
        orders: np.ndarray,
        starts: np.ndarray,
        lens: np.ndarray,
        where: int | np.ndarray,
    ) -> None:
        """Messages of this topic in ``buf``: log times, orders, data starts and lengths."""
        self.stamps.append(stamps)
        self.orders.append(orders)
        self.blocks.append(_Block(buf, starts, lens, stamps, where))

    def flush(self, path: Any) -> None:
        """Decode the blocks added since the last flush (and let their bytes go)."""
        if not self.blocks:
            return
        if not self.columnar or self.cls.cdr_layout is None:
            decode = self.decode
            for b in self.blocks:
                for k in range(len(b.starts)):
                    try:
                        assert decode is not None
                        self.records.append(decode(self._message(b, k)))
                    except LogFormatError:
                        raise
                    except Exception as exc:
                        raise self._fail(path, b, k, exc) from exc
        else:
            self.parts.append(self._decode(path))
        self.blocks = []

    def finish(self, path: Any) -> TopicColumns:
        self.flush(path)
        stamps = np.concatenate(self.stamps) if self.stamps else np.zeros(0, np.int64)
        orders = np.concatenate(self.orders) if self.orders else np.zeros(0, np.int64)
        out = TopicColumns(self.topic, stamps, orders)
        if self.cls.cdr_layout is None:
            out.records = self.records
        elif not self.columnar:
            self._from_records(out, self.records)
        elif self.parts:
            assert self.layout is not None
            out.values = {
                f: np.concatenate([p[f] for p in self.parts]) if len(self.parts) > 1 else v
                for f, v in self.parts[0].items()
            }
            out.names = self.layout.names
        else:
            out.values = {f: np.zeros((0,)) for f in self.cls.cdr_columns.values()}
        return _in_file_order(out)

    # -- record by record ---------------------------------------------------------------

    def _message(self, b: _Block, k: int) -> bytes:
        s = int(b.starts[k])
        return b.buf[s : s + int(b.lens[k])].tobytes()

    def _fail(self, path: Any, b: _Block, k: int, exc: Exception) -> LogFormatError:
        chunk = int(b.where[k]) if isinstance(b.where, np.ndarray) else b.where
        return LogFormatError(
            f"{path}: message on {self.topic} at log time {int(b.stamps[k])} (chunk at byte "
            f"{chunk}) does not decode as {self.cls.schema_name}: {exc}"
        )

    def _from_records(self, out: TopicColumns, records: list[TopicRecord]) -> None:
        """Columns of records decoded one by one (a msgdef other than the class's)."""
        cols = self.cls.cdr_columns
        names = {tuple(r["name"]) for r in records} if "name" in self.cls.record_keys else set()
        if len(names) > 1:
            raise NotColumnarError(f"{self.topic}: the names change within the recording")
        out.names = list(next(iter(names))) if names else None
        for f in cols.values():
            try:
                out.values[f] = np.array([np.asarray(r[f]) for r in records])
            except ValueError as exc:
                raise NotColumnarError(f"{self.topic}.{f}: rows of different lengths") from exc

    # -- columns ------------------------------------------------------------------------

    def _layout(self, path: Any) -> _Layout:
        cls = self.cls
        assert cls.cdr_layout is not None and cls.cdr_fields is not None
        first = self.blocks[0]
        template = self._message(first, 0)
        try:
            regions = cls.cdr_layout(template)
            head = cls(*cls.cdr_fields(template))
        except Exception as exc:
            raise self._fail(path, first, 0, exc) from exc
        mask = np.ones(len(template), dtype=bool)
        mask[4:12] = False  # the stamp
        wanted: list[tuple[str, int, np.dtype[Any], int]] = []
        for key, off, dtype, count in regions:
            dt = np.dtype(dtype)
            mask[off : off + dt.itemsize * count] = False
            if key is not None and key in cls.cdr_columns:
                wanted.append((cls.cdr_columns[key], off, dt, count))
        return _Layout(
            np.frombuffer(template, dtype=np.uint8),
            mask,
            wanted,
            {f for f, _, _, _ in wanted if np.ndim(head[f]) == 0},
            list(head["name"]) if "name" in cls.record_keys else None,
        )

    def _decode(self, path: Any) -> dict[str, np.ndarray]:
        """The values of the pending blocks' messages, one row per message."""
        if self.layout is None:
            self.layout = self._layout(path)
        lay = self.layout
        length = len(lay.template)
        n_total = sum(len(b.starts) for b in self.blocks)
        values = {
            f: np.empty((n_total,) if f in lay.scalar else (n_total, count), dtype=dt)
            for f, _, dt, count in lay.wanted
        }
        # every message of the template's length, gathered into one (k, length) array
        parts, where_parts = [], []
        odd: list[tuple[_Block, int, int]] = []  # decoded alone: (block, index, row)
        base = 0
        for b in self.blocks:
            m = len(b.starts)
            if bool(np.all(b.lens == length)):
                same = np.arange(m)
                parts.append(gather_rows(b.buf, b.starts, length))
            else:
                same = np.flatnonzero(b.lens == length)
                odd += [(b, k, base + k) for k in np.flatnonzero(b.lens != length).tolist()]
                parts.append(gather_rows(b.buf, b.starts[same], length))
            where_parts.append((b, base, same))
            base += m
        rows = np.concatenate(parts) if len(parts) > 1 else parts[0]
        at = np.concatenate([base + same for _, base, same in where_parts])
        bad = np.any((rows != lay.template) & lay.mask, axis=1)
        if bad.any():
            bad_rows = set(at[bad].tolist())
            for b, base, same in where_parts:
                odd += [(b, k, base + k) for k in same.tolist() if base + k in bad_rows]
            rows, at = rows[~bad], at[~bad]
        for f, off, dt, count in lay.wanted:
            col = np.ascontiguousarray(rows[:, off : off + dt.itemsize * count]).view(dt)
            values[f][at] = col[:, 0] if f in lay.scalar else col
        cls = self.cls
        assert cls.cdr_fields is not None
        for b, k, g in odd:
            try:
                rec = cls(*cls.cdr_fields(self._message(b, k)))
            except Exception as exc:
                raise self._fail(path, b, k, exc) from exc
            if lay.names is not None and list(rec["name"]) != lay.names:
                raise NotColumnarError(f"{self.topic}: the names change within the recording")
            for f, _, _, count in lay.wanted:
                v = np.asarray(rec[f])
                if v.size != count:
                    raise NotColumnarError(
                        f"{self.topic}.{f}: {v.size} values at log time "
                        f"{int(b.stamps[k])}, {count} before"
                    )
                values[f][g] = v
        return values


def _in_file_order(c: TopicColumns) -> TopicColumns:
    """``c`` with its rows in file order (a topic on two channels of one chunk gathers
    them channel by channel)."""
    if len(c.order) < 2 or bool(np.all(c.order[1:] > c.order[:-1])):
        return c
    perm = np.argsort(c.order, kind="stable")
    c.log_time_ns, c.order = c.log_time_ns[perm], c.order[perm]
    c.values = {k: v[perm] for k, v in c.values.items()}
    if c.records is not None:
        c.records = [c.records[i] for i in perm.tolist()]
    return c


def encode_columns(
    cls: TopicSpec,
    stamps_ns: np.ndarray,
    values: dict[str, np.ndarray],
    names: list[str] | None = None,
) -> list[bytes]:
    """The CDR bytes of m records of ``cls`` given as columns (``values`` by record field,
    one row per record; ``names``: a JointState's constant names), each the bytes
    ``cls.cdr_pack`` gives for it. The first record goes through ``cdr_pack`` (validated);
    the others are its bytes with their stamp and values put in at the layout's offsets
    (``cdr_layout``), so every value must already be the record's type (floats finite or
    not, counts in range: columns this package decoded or computed itself)."""
    m = len(stamps_ns)
    if m == 0:
        return []
    if cls.cdr_layout is None or cls.cdr_pack is None:
        raise TypeError(f"{cls.__name__} has no column layout")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    sec, nsec = np.divmod(stamps, 1_000_000_000)
    if m and (sec.min() < -(2**31) or sec.max() >= 2**31):
        raise BadRecordError(f"{cls.topic}: a stamp does not fit a ROS 2 Time (int32 seconds)")
    first: dict[str, Any] = {f: values[f][0] for f in cls.cdr_columns.values()}
    if names is not None:
        first["name"] = names
    template = cls.cdr_pack(int(stamps[0]), cls(**first))
    length = len(template)
    out = np.empty((m, length), dtype=np.uint8)
    out[:] = np.frombuffer(template, dtype=np.uint8)
    out[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(m, 4)
    out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(m, 4)
    for key, off, dtype, count in cls.cdr_layout(template):
        f = cls.cdr_columns.get(key) if key is not None else None
        if f is None:
            continue
        dt = np.dtype(dtype)
        v = np.ascontiguousarray(np.asarray(values[f]).reshape(m, count), dtype=dt)
        out[:, off : off + dt.itemsize * count] = v.view(np.uint8).reshape(m, -1)
    blob = out.tobytes()
    return [blob[i : i + length] for i in range(0, m * length, length)]
