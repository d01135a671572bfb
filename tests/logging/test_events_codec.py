"""/events: Log.name is the logger, the code leads Log.msg; files from before decode too."""

from __future__ import annotations

import pytest
from mcap_ros2.writer import Writer as Ros2Writer

from continuum_wrench.errors import BadRecordError
from continuum_wrench.logging import McapRecorder, open_recording
from continuum_wrench.logging.topics import LOG_MSGDEF, Event

from .records import EVENTS

T0 = 3_000_000_000


def test_events_round_trip_with_the_code_in_msg_and_the_logger_in_name(tmp_path):
    path = tmp_path / "ev.mcap"
    events = [*EVENTS, {"level": "info", "code": "TARE", "text": ""}]
    events.append({"level": "warn", "code": "X", "text": "a: b: c"})  # ': ' in the text
    with McapRecorder(path) as rec:
        for i, e in enumerate(events):
            rec.publish("/events", T0 + i, e)
    with open_recording(path) as r:
        got = [rec for _, _, rec in r.iter()]
    assert got == [Event(**e) for e in events]
    with open_recording(path) as r:
        raw = [m.data for m in r.iter_raw()]
    assert b"continuum_wrench\0" in raw[0] and b"run.start: recording started\0" in raw[0]
    msg = Event.message(T0, Event(**EVENTS[0]))
    assert (msg["name"], msg["msg"]) == ("continuum_wrench", "run.start: recording started")


def test_a_recording_with_the_code_in_log_name_still_decodes(tmp_path):
    """Recordings written before issue 17 put the code in Log.name (no logger name)."""
    path = tmp_path / "old.mcap"
    with open(path, "wb") as fh:
        w = Ros2Writer(fh)
        schema = w.register_msgdef("rcl_interfaces/msg/Log", LOG_MSGDEF)
        for i, e in enumerate(EVENTS):
            old = {
                "stamp": {"sec": 3, "nanosec": i},
                "level": {"info": 20, "warn": 30, "error": 40}[e["level"]],
                "name": e["code"],
                "msg": e["text"],
                "file": "",
                "function": "",
                "line": 0,
            }
            w.write_message("/events", schema, old, log_time=T0 + i, publish_time=T0 + i)
        w.finish()
    for fast in (True, False):
        from continuum_wrench.logging import Recording

        with Recording(path, fast_decode=fast) as r:
            got = [rec for _, _, rec in r.iter()]
        assert got == [Event(**e) for e in EVENTS]


@pytest.mark.parametrize("code", ["", "A: B"])
def test_an_event_code_that_would_not_decode_back_is_refused(tmp_path, code):
    with McapRecorder(tmp_path / "x.mcap") as rec, pytest.raises(BadRecordError, match="code"):
        rec.publish("/events", T0, {"level": "info", "code": code, "text": "t"})


def test_every_channel_offers_its_qos_as_rosbag2_writes_it(tmp_path):
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    from continuum_wrench.logging.mcap_format import channel_metadata

    path = tmp_path / "qos.mcap"
    with McapRecorder(path) as rec:
        rec.publish("/events", T0, EVENTS[0])
        rec.publish("/wrench/estimate", T0, {"force_n": [0, 0, 1], "torque_nm": [0, 0, 0]})
    with AnyReader([Path(path)]) as r:
        profiles = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
        assert sum(1 for _ in r.messages()) == 2
    assert set(profiles) == {"/events", "/wrench/estimate"}
    for (qos,) in profiles.values():
        assert (qos.reliability.name, qos.durability.name) == ("RELIABLE", "VOLATILE")
        assert (qos.history.name, qos.depth) == ("KEEP_LAST", 10)

    from continuum_wrench.logging import TfStatic, WrenchEstimate

    class Latched:
        topic = "/robot/description"
        latched = True

    for cls in (TfStatic, Latched):  # the topic class says it is latched
        assert "durability: transient_local" in channel_metadata(cls)["offered_qos_profiles"]
    assert "durability: volatile" in channel_metadata(WrenchEstimate)["offered_qos_profiles"]
