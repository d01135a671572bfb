"""``Recording.columns``: a recording's topics as numpy columns, the same values as the record
iterator, through the message indexes or (a file cut short) by walking the chunks; malformed
messages are a LogFormatError naming the topic; ``encode_columns`` gives ``cdr_pack``'s bytes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.errors import LogFormatError
from continuum_wrench.logging import (
    BackboneState,
    EstimateQuality,
    Event,
    LoadCellRaw,
    McapRecorder,
    RobotConfiguration,
    SimTruthWrench,
    Tf,
    WrenchEstimate,
    open_recording,
)
from continuum_wrench.logging.columns import NotColumnarError, encode_columns

NAMES = [f"s{s}b{b}" for s in (1, 2, 3) for b in (1, 2, 3)]
PSI = ["theta1L", "delta1", "theta2L", "delta2", "theta3L", "delta3"]
COLUMN_TOPICS = (
    LoadCellRaw.topic,
    BackboneState.topic,
    RobotConfiguration.topic,
    WrenchEstimate.topic,
    EstimateQuality.topic,
    SimTruthWrench.topic,
)
T0 = 1_700_000_000 * 10**9


def _write(path: Path, n: int, chunk_size: int = 4096) -> None:
    rng = np.random.default_rng(3)
    with McapRecorder(path, chunk_size=chunk_size) as rec:
        for i in range(n):
            st = T0 + i * 10**6 + (7 if i % 5 == 0 else 0)  # some stamps off the grid
            rec.publish(
                LoadCellRaw.topic,
                st,
                LoadCellRaw(i, rng.integers(0, 4096, 9), np.zeros(9, np.uint8)),
            )
            rec.publish(
                BackboneState.topic,
                st,
                BackboneState(NAMES, rng.normal(size=9), rng.normal(size=9)),
            )
            rec.publish(RobotConfiguration.topic, st, RobotConfiguration(PSI, rng.normal(size=6)))
            rec.publish(
                WrenchEstimate.topic, st, WrenchEstimate(rng.normal(size=3), rng.normal(size=3))
            )
            rec.publish(
                EstimateQuality.topic,
                st,
                EstimateQuality(bool(i % 3), *rng.normal(size=4).tolist()),
            )
            if i % 2:
                w = rng.normal(size=6)
                rec.publish(SimTruthWrench.topic, st, SimTruthWrench(w[:3], w[3:]))
            if i % 17 == 0:
                rec.publish(Tf.topic, st, Tf([("base", f"disk_{i}", [0, 0, i], [0, 0, 0, 1])]))
                rec.publish(Event.topic, st, Event("info", "TICK", f"sample {i}"))


def _check_against_records(path: Path) -> None:
    topics = (*COLUMN_TOPICS, Tf.topic, Event.topic)
    with open_recording(path) as r:
        cols = r.columns(topics)
        records: dict[str, list] = {t: [] for t in topics}
        for topic, stamp, rec in r.iter(topics=topics):
            records[topic].append((stamp, rec))
    for topic in topics:
        c, recs = cols[topic], records[topic]
        assert len(c) == len(recs) > 0, topic
        assert c.log_time_ns.tolist() == [s for s, _ in recs]
        assert np.all(np.diff(c.order) > 0)
        if c.records is not None:
            assert [dict(r) for r in c.records] == [dict(r) for _, r in recs]
            continue
        for field, values in c.values.items():
            expect = np.array([np.asarray(r[field]) for _, r in recs])
            assert np.array_equal(values, expect), (topic, field)
        if "name" in recs[0][1]:
            assert c.names == list(recs[0][1]["name"])
    # file order across topics: the orders sort the messages as the file has them
    merged = sorted((int(o), t) for t in topics for o in cols[t].order)
    with open_recording(path) as r:
        assert [t for _, t in merged] == [m.channel.topic for m in r.iter_raw(topics=topics)]


def test_columns_hold_the_records_values(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _write(path, 400)
    _check_against_records(path)


def test_a_file_cut_short_is_walked_to_the_same_columns(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _write(path, 400)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # no summary, the last chunk cut off
    with open_recording(cut) as r:
        assert r.truncated
    _check_against_records(cut)


def test_a_malformed_message_names_its_topic_and_chunk(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    good = LoadCellRaw.cdr_pack(T0, LoadCellRaw(1, [1] * 9, [0] * 9))
    with McapRecorder(path) as rec:
        rec.write_encoded([(LoadCellRaw.topic, T0 + i, good) for i in range(5)])
        rec.write_encoded([(LoadCellRaw.topic, T0 + 5, good[:-12])])  # counts cut short
    with open_recording(path) as r, pytest.raises(LogFormatError) as err:
        r.columns([LoadCellRaw.topic])
    assert "/loadcell/raw" in str(err.value) and "chunk at byte" in str(err.value)
    assert str(T0 + 5) in str(err.value)


def test_changing_names_are_not_columns(tmp_path: Path) -> None:
    path = tmp_path / "names.mcap"
    with McapRecorder(path) as rec:
        for i, names in enumerate((NAMES, [n.upper() for n in NAMES])):
            rec.publish(BackboneState.topic, T0 + i, BackboneState(names, [0.0] * 9, [0.0] * 9))
    with open_recording(path) as r, pytest.raises(NotColumnarError):
        r.columns([BackboneState.topic])


floats = st.floats(allow_nan=False, width=64) | st.sampled_from([math.inf, -0.0, 5e-324])


@settings(max_examples=30, deadline=None)
@given(
    stamps=st.lists(st.integers(-(2**31) * 10**9, 2**31 * 10**9 - 1), min_size=1, max_size=8),
    seed=st.integers(0, 2**32 - 1),
    special=floats,
)
def test_encode_columns_gives_cdr_pack_bytes(stamps, seed, special) -> None:
    rng = np.random.default_rng(seed)
    m = len(stamps)
    s = np.array(stamps, dtype=np.int64)
    pos = rng.normal(size=(m, 9))
    pos[0, 0] = special
    cases = [
        (
            LoadCellRaw,
            {
                "seq": rng.integers(0, 2**32, m),
                "counts": rng.integers(0, 2**16, (m, 9)),
                "status": rng.integers(0, 256, (m, 9)),
            },
            None,
        ),
        (BackboneState, {"position": pos, "effort": rng.normal(size=(m, 9))}, NAMES),
        (RobotConfiguration, {"psi_rad": rng.normal(size=(m, 6))}, PSI),
        (WrenchEstimate, {"force_n": pos[:, :3], "torque_nm": rng.normal(size=(m, 3))}, None),
        (
            EstimateQuality,
            {
                "valid": rng.integers(0, 2, m).astype(bool),
                **{
                    k: rng.normal(size=m)
                    for k in ("condition", "force_bound_n", "moment_bound_nm", "chi")
                },
            },
            None,
        ),
    ]
    for cls, values, names in cases:
        got = encode_columns(cls, s, values, names)
        for k in range(m):
            row = {f: v[k] for f, v in values.items()}
            if names is not None:
                row["name"] = names
            assert got[k] == cls.cdr_pack(int(s[k]), cls(**row)), cls.topic


def test_encode_columns_refuses_a_stamp_cdr_pack_refuses() -> None:
    from continuum_wrench.errors import BadRecordError

    values = {"force_n": np.zeros((2, 3)), "torque_nm": np.zeros((2, 3))}
    late = np.array([T0, 2**31 * 10**9], dtype=np.int64)
    with pytest.raises(BadRecordError):
        WrenchEstimate.cdr_pack(int(late[1]), WrenchEstimate([0.0] * 3, [0.0] * 3))
    with pytest.raises(BadRecordError, match="int32 seconds"):
        encode_columns(WrenchEstimate, late, values)


def test_columns_read_a_few_chunks_at_a_time_alike(tmp_path: Path, monkeypatch) -> None:
    from continuum_wrench.logging import reader

    path = tmp_path / "a.mcap"
    _write(path, 400)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-5000])
    monkeypatch.setattr(reader, "GROUP_BYTES", 5000)  # a group of one or two chunks
    _check_against_records(path)
    _check_against_records(cut)
