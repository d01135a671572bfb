"""Sinks and sources of records: the topic records, MCAP recorder and reader, recovery,
Rerun live view.

Use ``from continuum_wrench.logging import X``. The topic table's public names
(:mod:`continuum_wrench.logging.topics`: the record classes, ``TOPICS``, ``spec``, the
message definitions) are this package's too. The Rerun sink is imported lazily
(``RerunSink``) so that recording works without the ``view`` extra. See docs/logging.md.
"""

from __future__ import annotations

from typing import Any

from continuum_wrench.logging import topics as _topics
from continuum_wrench.logging.mcap_format import RecordingInfo
from continuum_wrench.logging.reader import RawMessage, Recording, open_recording, recording_files
from continuum_wrench.logging.recorder import McapRecorder
from continuum_wrench.logging.recover import RecoverReport, recover
from continuum_wrench.logging.sinks import FanOut, IdleTimeSink, QueuedSink, Sink
from continuum_wrench.logging.topics import *  # noqa: F403 (its __all__, listed once)

__all__ = [
    "FanOut",
    "IdleTimeSink",
    "McapRecorder",
    "QueuedSink",
    "RawMessage",
    "Recording",
    "RecordingInfo",
    "RecoverReport",
    "RerunSink",  # noqa: F405 (lazy: __getattr__)
    "Sink",
    "open_recording",
    "recording_files",
    "recover",
    *_topics.__all__,
]


def __getattr__(name: str) -> Any:
    if name == "RerunSink":
        from continuum_wrench.logging.rerun_sink import RerunSink

        return RerunSink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
