"""A recording as ROS 2 users read it (rosbags): one stamp per sample on the system clock,
the wrench's frame in TF, the 3D topic, and raw CAN frames (``--record-can``, export-can)."""

from __future__ import annotations

import json
import time
from collections import Counter, defaultdict
from pathlib import Path

import can
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from continuum_wrench.cli import main

PER_SAMPLE = ("/loadcell/raw", "/backbone/state", "/wrench/estimate", "/wrench/estimate/quality")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, int, int]:
    d = tmp_path_factory.mktemp("rec")
    path, stats = d / "run.mcap", d / "stats.json"
    before = time.time_ns()
    argv = ["run", "--backend", "sim://?clock=virtual", "--duration", "1.5", "--record"]
    code = main([*argv, str(path), "--record-can", "--stats-json", str(stats)])
    after = time.time_ns()
    assert code == 0
    return path, json.loads(stats.read_text()), before, after


def test_every_sample_has_its_own_stamp_on_the_system_clock(recording) -> None:
    path, summary, before, after = recording
    stamps: dict[str, list[int]] = defaultdict(list)
    headers: list[int] = []
    with AnyReader([path]) as r:
        for conn, t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)  # every message deserialises
            stamps[conn.topic].append(t)
            if conn.topic == "/wrench/estimate":
                headers.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    n = summary["samples"]
    for topic in PER_SAMPLE:
        assert len(stamps[topic]) == len(set(stamps[topic])) == n, topic
    est = np.array(stamps["/wrench/estimate"])
    assert headers == est.tolist()  # header.stamp = log_time
    # the device's period apart (virtual clock: exactly), on the system clock of this run
    assert set(np.diff(est).tolist()) == {1_000_000}
    assert before - 5 * 10**9 < est[0] and est[-1] < after + 5 * 10**9
    q = summary["sample_clock"]
    assert q["method"] == "min-delay" and q["samples"] == n and q["resets"] == 0
    assert q["link_clock"] == "virtual"
    from mcap.reader import make_reader

    with path.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["sample_clock"]["samples"] == str(n)  # recorded with the file, at its end
    assert meta["sample_clock"]["link_clock"] == "virtual"
    assert int(meta["sample_clock"]["wall_offset_ns"]) == q["wall_offset_ns"]


def test_the_wrench_frame_is_in_tf_and_the_3d_topic_shows_the_robot(recording) -> None:
    path, _summary, _b, _a = recording
    seen: Counter[str] = Counter()
    frame = None
    tf_children: set[tuple[str, str]] = set()
    static: set[tuple[str, str]] = set()
    markers = None
    with AnyReader([path]) as r:
        for conn, _t, raw in r.messages():
            seen[conn.topic] += 1
            msg = r.deserialize(raw, conn.msgtype)
            if conn.topic == "/wrench/estimate" and frame is None:
                frame = msg.header.frame_id
            elif conn.topic == "/tf":
                tf_children |= {(x.header.frame_id, x.child_frame_id) for x in msg.transforms}
            elif conn.topic == "/tf_static":
                static |= {(x.header.frame_id, x.child_frame_id) for x in msg.transforms}
            elif conn.topic == "/robot/markers" and markers is None:
                markers = msg
        types = {c.topic: c.msgtype for c in r.connections}
    assert types["/tf"] == types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert types["/robot/markers"] == "visualization_msgs/msg/MarkerArray"
    assert frame == "wrench_point" and ("base", "wrench_point") in tf_children
    assert {("base", f"disk_{k}") for k in (1, 2, 3)} <= tf_children
    assert static == {("disk_3", "probe_tip")} and seen["/tf_static"] == 1
    assert seen["/tf"] >= 20 and seen["/robot/markers"] >= 5  # one per 50 and 200 samples
    assert seen["/robot/markers"] == (seen["/tf"] + 3) // 4
    kinds = Counter((m.ns, m.type) for m in markers.markers)
    assert kinds == {("backbone", 4): 1, ("disk", 3): 3, ("force", 0): 1}


def test_raw_can_frames_are_recorded_both_ways_and_export_to_asc(recording, tmp_path) -> None:
    path, _summary, _b, _a = recording
    out = tmp_path / "frames.asc"
    assert main(["export-can", str(path), str(out), "--json"]) == 0
    frames = list(can.ASCReader(str(out)))
    rx = [f for f in frames if f.is_rx]
    tx = [f for f in frames if not f.is_rx]
    ids_rx = Counter(f.arbitration_id for f in rx)
    ids_tx = Counter(f.arbitration_id for f in tx)
    assert ids_rx[0x100] >= 3 * 1400  # LC_SAMPLE: three frames per sample
    # the host's heartbeat (on the virtual clock: the time grants, which stand for it)
    assert ids_tx[0x700] + ids_tx[0x703] >= 100
    assert all(len(f.data) == f.dlc for f in frames if not f.is_remote_frame)
    # on the virtual clock the frames are on the samples' time base: the same span
    spans = {}
    with AnyReader([path]) as r:
        for topic in ("/can/rx", "/wrench/estimate"):
            ts = [t for c, t, _raw in r.messages([c for c in r.connections if c.topic == topic])]
            spans[topic] = (min(ts), max(ts))
    (c0, c1), (w0, w1) = spans["/can/rx"], spans["/wrench/estimate"]
    assert abs((c1 - c0) - (w1 - w0)) < 0.05 * (w1 - w0) and abs(c0 - w0) < 50_000_000


def test_record_can_is_refused_by_name_without_a_file_or_a_can_link(tmp_path, capsys) -> None:
    assert main(["run", "--duration", "0.2", "--record-can"]) == 2
    assert "--record OUT.mcap" in capsys.readouterr().err
    argv = ["run", "--backend", "sim+serial://", "--duration", "0.2", "--record-can"]
    assert main([*argv, "--record", str(tmp_path / "x.mcap")]) == 2
    assert "needs a CAN link" in capsys.readouterr().err
