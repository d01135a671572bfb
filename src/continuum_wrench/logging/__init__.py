"""Sinks and sources of records: MCAP recorder and reader, recovery, Rerun live view.

Use ``from continuum_wrench.logging import X``. The Rerun sink is imported lazily
(``RerunSink``) so that recording works without the ``view`` extra. See docs/logging.md.
"""

from __future__ import annotations

from typing import Any

from continuum_wrench.logging.mcap_io import (
    McapRecorder,
    RawMessage,
    Recording,
    RecordingInfo,
    open_recording,
    recording_files,
)
from continuum_wrench.logging.recover import RecoverReport, recover
from continuum_wrench.logging.sinks import FanOut, IdleTimeSink, QueuedSink, Sink
from continuum_wrench.logging.topics import (
    DISPLAY_TOPICS,
    LOG_LEVELS,
    REPLAY_TOPICS,
    TOPICS,
    TopicSpec,
    check_record,
    spec,
)

__all__ = [
    "DISPLAY_TOPICS",
    "LOG_LEVELS",
    "REPLAY_TOPICS",
    "TOPICS",
    "FanOut",
    "IdleTimeSink",
    "McapRecorder",
    "QueuedSink",
    "RawMessage",
    "Recording",
    "RecordingInfo",
    "RecoverReport",
    "RerunSink",
    "Sink",
    "TopicSpec",
    "check_record",
    "open_recording",
    "recording_files",
    "recover",
    "spec",
]


def __getattr__(name: str) -> Any:
    if name == "RerunSink":
        from continuum_wrench.logging.rerun_sink import RerunSink

        return RerunSink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
