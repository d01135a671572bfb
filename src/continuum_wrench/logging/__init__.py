"""Sinks and sources of records: the topic records, MCAP recorder and reader, recovery,
Rerun live view.

Use ``from continuum_wrench.logging import X``. The Rerun sink is imported lazily
(``RerunSink``) so that recording works without the ``view`` extra. See docs/logging.md.
"""

from __future__ import annotations

from typing import Any

from continuum_wrench.logging.mcap_format import RecordingInfo
from continuum_wrench.logging.reader import RawMessage, Recording, open_recording, recording_files
from continuum_wrench.logging.recorder import McapRecorder
from continuum_wrench.logging.recover import RecoverReport, recover
from continuum_wrench.logging.sinks import FanOut, IdleTimeSink, QueuedSink, Sink
from continuum_wrench.logging.topics import (
    DISPLAY_TOPICS,
    LOG_LEVELS,
    RECORD_TYPES,
    REPLAY_TOPICS,
    TOPICS,
    BackboneState,
    CycleTiming,
    EstimateQuality,
    Event,
    LoadCellRaw,
    RobotConfiguration,
    RobotShape,
    SimTruthWrench,
    TeleopFeedback,
    TeleopStatus,
    TeleopTarget,
    TeleopTip,
    TopicRecord,
    TopicSpec,
    WrenchEstimate,
    check_record,
    spec,
    table,
)

__all__ = [
    "DISPLAY_TOPICS",
    "LOG_LEVELS",
    "RECORD_TYPES",
    "REPLAY_TOPICS",
    "TOPICS",
    "BackboneState",
    "CycleTiming",
    "EstimateQuality",
    "Event",
    "FanOut",
    "IdleTimeSink",
    "LoadCellRaw",
    "McapRecorder",
    "QueuedSink",
    "RawMessage",
    "Recording",
    "RecordingInfo",
    "RecoverReport",
    "RerunSink",
    "RobotConfiguration",
    "RobotShape",
    "SimTruthWrench",
    "Sink",
    "TeleopFeedback",
    "TeleopStatus",
    "TeleopTarget",
    "TeleopTip",
    "TopicRecord",
    "TopicSpec",
    "WrenchEstimate",
    "check_record",
    "open_recording",
    "recording_files",
    "recover",
    "spec",
    "table",
]


def __getattr__(name: str) -> Any:
    if name == "RerunSink":
        from continuum_wrench.logging.rerun_sink import RerunSink

        return RerunSink
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
