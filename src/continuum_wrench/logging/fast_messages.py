"""The recorder's fast path for Message records: one ``struct.pack`` per message.

It reaches into the mcap writer's private state (checked by :meth:`FastMessages.attach`,
which declines an mcap whose state differs, and the recorder then uses the public path).
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable
from typing import Any

from mcap.records import MessageIndex

__all__ = ["FastMessages"]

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
