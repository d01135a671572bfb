"""Rebuild a valid, indexed MCAP file from a recording whose writer died.

A process killed mid-recording (or stopped by a full disk) leaves a file without summary
and possibly with a half-written last chunk. ``recover`` copies the header's metadata and
attachments and every complete, CRC-valid chunk's messages into a new file with a full
summary, so every MCAP tool opens it again. Chunks that fail their CRC are skipped and
counted; the cut-off tail is reported.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType
from mcap.writer import Writer as _McapWriter

from continuum_wrench.errors import LogFormatError, RecordingError
from continuum_wrench.logging.reader import open_recording

__all__ = ["RecoverReport", "recover"]


@dataclass(frozen=True)
class RecoverReport:
    """What ``recover`` saved."""

    in_path: str
    out_path: str
    messages: dict[str, int] = field(default_factory=dict)
    total_messages: int = 0
    was_complete: bool = False
    truncated_at_byte: int | None = None
    input_bytes: int = 0
    skipped_chunks: int = 0
    metadata: list[str] = field(default_factory=list)
    attachments: list[str] = field(default_factory=list)
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def recover(in_path: str | Path, out_path: str | Path) -> RecoverReport:
    """Copy every complete chunk of ``in_path`` into a new indexed MCAP at ``out_path``."""
    src, dst = Path(in_path), Path(out_path)
    if src.resolve() == dst.resolve():
        raise RecordingError("recover needs a different output path than its input")
    counts: Counter[str] = Counter()
    first = last = None
    tmp = dst.with_name(dst.name + ".partial")
    with open_recording(src) as rec:
        try:
            with open(tmp, "wb") as fh:
                w = _McapWriter(fh, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
                w.start(profile=rec.profile, library=rec.library or "continuum-wrench recover")
                for name, meta in rec.metadata.items():
                    w.add_metadata(name, meta)
                for name, data in rec.attachments.items():
                    media = (
                        "application/toml" if name.endswith(".toml") else "application/octet-stream"
                    )
                    w.add_attachment(0, 0, name, media, data)
                schema_ids: dict[int, int] = {}
                channel_ids: dict[int, int] = {}
                for m in rec.iter_raw(skip_bad_chunks=True):
                    cid = channel_ids.get(m.channel.id)
                    if cid is None:
                        sid = schema_ids.get(m.schema.id)
                        if sid is None:
                            sid = w.register_schema(m.schema.name, m.schema.encoding, m.schema.data)
                            schema_ids[m.schema.id] = sid
                        cid = w.register_channel(
                            m.channel.topic,
                            m.channel.message_encoding,
                            sid,
                            dict(m.channel.metadata),
                        )
                        channel_ids[m.channel.id] = cid
                    w.add_message(cid, m.log_time_ns, m.data, m.publish_time_ns, m.sequence)
                    counts[m.channel.topic] += 1
                    first = m.log_time_ns if first is None else min(first, m.log_time_ns)
                    last = m.log_time_ns if last is None else max(last, m.log_time_ns)
                w.finish()
            os.replace(tmp, dst)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise RecordingError(f"cannot write recovered file {dst}: {exc}") from exc
        except LogFormatError:
            tmp.unlink(missing_ok=True)
            raise
        return RecoverReport(
            in_path=str(src),
            out_path=str(dst),
            messages=dict(sorted(counts.items())),
            total_messages=sum(counts.values()),
            was_complete=rec.complete,
            truncated_at_byte=rec.truncated_at,
            input_bytes=src.stat().st_size,
            skipped_chunks=rec.skipped_chunks,
            metadata=sorted(rec.metadata),
            attachments=sorted(rec.attachments),
            first_log_time_ns=first,
            last_log_time_ns=last,
        )
