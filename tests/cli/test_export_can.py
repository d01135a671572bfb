"""``export-can``: /can/rx and /can/tx of an MCAP to ASC and BLF, read back by python-can."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from mcap_ros2.writer import Writer

from continuum_wrench.actuation.can_codec import CanCodec
from continuum_wrench.actuation.can_record import (
    FRAME_MSGDEF,
    FRAME_SCHEMA,
    CanFrameRecord,
    decode_frame_message,
    encode_frame_message,
)
from continuum_wrench.actuation.messages import ActuatorSetpoints, HostHeartbeat, LoadCellSample
from continuum_wrench.cli import main
from continuum_wrench.errors import BadRecordError

T0 = 1_765_999_368_123_456_789  # ns since the epoch, with sub-millisecond digits


def _frames() -> list[CanFrameRecord]:
    codec = CanCodec(3)
    out: list[CanFrameRecord] = []
    t = T0

    def add(direction, arb_id, data, **kw):
        nonlocal t
        dlc = kw.pop("dlc", len(data))
        out.append(CanFrameRecord(t, direction, arb_id, data=data, dlc=dlc, bus="can0", **kw))
        t += 137_251  # 137.251 us apart

    sample = LoadCellSample(
        513, (0, 1, 2, 2048, 4095, 100, 200, 300, 400), (1, 0, 0, 0, 2, 0, 0, 0, 3)
    )
    for f in codec.encode(sample):
        add("rx", f.arbitration_id, f.data, is_extended=False, is_error=False, is_remote=False)
    for f in codec.encode(
        ActuatorSetpoints((0, 1, -1, 1000, -1000, 524287, -524288, 12345, -12345))
    ):
        add("tx", f.arbitration_id, f.data, is_extended=False, is_error=False, is_remote=False)
    (hb,) = codec.encode(HostHeartbeat(42))
    add("tx", hb.arbitration_id, hb.data, is_extended=False, is_error=False, is_remote=False)
    # another node's frames: an extended id, a remote request, an error frame, an empty frame
    add("rx", 0x1ABCDE0, b"\x09\x08", is_extended=True, is_error=False, is_remote=False)
    add("rx", 0x123, b"", dlc=4, is_extended=False, is_error=False, is_remote=True)
    add("rx", 0x0, b"", is_extended=False, is_error=True, is_remote=False)
    add("tx", 0x7FF, b"", is_extended=False, is_error=False, is_remote=False)
    return out


def _write_mcap(path: Path, frames: list[CanFrameRecord], extra_topic: bool = False) -> None:
    with path.open("wb") as f:
        w = Writer(f)
        if frames:
            schema = w.register_msgdef(FRAME_SCHEMA, FRAME_MSGDEF)
            for r in frames:
                msg = encode_frame_message(r.topic, r.timestamp_ns, r.record())
                w.write_message(
                    r.topic, schema, msg, log_time=r.timestamp_ns, publish_time=r.timestamp_ns
                )
        if extra_topic:
            schema = w.register_msgdef("std_msgs/msg/String", "string data\n")
            w.write_message("/other", schema, {"data": "hello"}, log_time=T0, publish_time=T0)
        w.finish()


def _fields(m: can.Message) -> tuple:
    return (
        m.arbitration_id,
        m.is_extended_id,
        m.is_remote_frame,
        m.is_error_frame,
        m.dlc,
        bytes(m.data),
        m.is_rx,
    )


def _expected(r: CanFrameRecord) -> tuple:
    return _fields(r.to_can_message())


@pytest.fixture
def recording(tmp_path: Path) -> tuple[Path, list[CanFrameRecord]]:
    frames = _frames()
    path = tmp_path / "rec.mcap"
    _write_mcap(path, frames, extra_topic=True)
    return path, frames


def test_frame_records_round_trip_through_the_message_dict():
    for r in _frames():
        msg = encode_frame_message(r.topic, r.timestamp_ns, r.record())
        assert len(msg["data"]) == 8 and msg["header"]["frame_id"] == "can0"

        class Obj:  # what mcap_ros2's decoder gives: attributes
            def __init__(self, d):
                for k, v in d.items():
                    setattr(self, k, Obj(v) if isinstance(v, dict) else v)

        back = CanFrameRecord.from_record(r.topic, r.timestamp_ns, decode_frame_message(Obj(msg)))
        assert back == r


@pytest.mark.parametrize(
    ("change", "what"),
    [
        ({"data": bytes(9), "dlc": 8}, "at most 8"),
        ({"id": 0x800}, "id"),
        ({"dlc": 3}, "dlc 3 for 2 data bytes"),
        ({"is_rtr": True}, "remote frame carries no data"),
        ({"frame_id": 3}, "frame_id"),
    ],
)
def test_a_frame_the_message_cannot_carry_is_refused(change, what):
    r = CanFrameRecord(T0, "rx", 0x100, False, False, False, 2, b"\x01\x02").record()
    with pytest.raises(BadRecordError, match=what):
        encode_frame_message("/can/rx", T0, {**r, **change})


def test_export_to_asc_and_blf_keeps_every_frame(recording, tmp_path, capsys):
    path, frames = recording
    asc, blf = tmp_path / "out.asc", tmp_path / "out.blf"
    assert main(["export-can", str(path), str(asc)]) == 0
    assert "6 rx + 5 tx frames" in capsys.readouterr().out
    assert main(["export-can", str(path), str(blf), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["rx_frames"], report["tx_frames"]) == (6, 5)
    assert (report["first_stamp_ns"], report["last_stamp_ns"]) == (
        frames[0].timestamp_ns,
        frames[-1].timestamp_ns,
    )

    expected = [_expected(r) for r in frames]
    stamps = [r.timestamp_ns / 1e9 for r in frames]
    with can.BLFReader(blf) as reader:
        got = list(reader)
    assert [_fields(m) for m in got] == expected
    assert [m.timestamp for m in got] == pytest.approx(stamps, abs=2e-6)  # BLF keeps ns

    # ASC: times relative to the first frame to the microsecond, its start date to the ms
    with can.ASCReader(asc) as reader:
        rel = list(reader)
    with can.ASCReader(asc, relative_timestamp=False) as reader:
        absolute = list(reader)
    for m, e in zip(rel, expected, strict=True):
        if m.is_error_frame:  # an ASC error line has no id type: python-can reads the default
            assert _fields(m)[2:] == e[2:] and m.arbitration_id == e[0]
        else:
            assert _fields(m) == e
    assert [m.timestamp for m in rel] == pytest.approx([s - stamps[0] for s in stamps], abs=1.5e-6)
    assert [m.timestamp for m in absolute] == pytest.approx(stamps, abs=1e-3)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_missing_input_file(tmp_path, capsys):
    out = tmp_path / "out.asc"
    assert main(["export-can", str(tmp_path / "missing.mcap"), str(out)]) == 2
    assert "recording not found" in _one_line(capsys)
    assert not out.exists()


def test_a_recording_without_can_frames(tmp_path, capsys):
    path = tmp_path / "nocan.mcap"
    _write_mcap(path, [], extra_topic=True)
    out = tmp_path / "out.blf"
    assert main(["export-can", str(path), str(out)]) == 2
    line = _one_line(capsys)
    assert "no CAN frames (/can/rx or /can/tx)" in line and "--record-can" in line
    assert not out.exists()


def test_an_unknown_output_suffix(recording, tmp_path, capsys):
    path, _ = recording
    for name in ("out.csv", "out"):
        assert main(["export-can", str(path), str(tmp_path / name)]) == 2
        line = _one_line(capsys)
        assert "unknown CAN log format" in line and ".asc, .blf" in line
        assert not (tmp_path / name).exists()


def test_an_input_that_is_not_an_mcap(tmp_path, capsys):
    path = tmp_path / "bad.mcap"
    path.write_text("not an mcap file\n" * 10)
    out = tmp_path / "out.asc"
    assert main(["export-can", str(path), str(out)]) == 2
    assert "is not an MCAP file" in _one_line(capsys)
    assert not out.exists()


def test_a_recording_cut_short_by_a_crash_exports_what_it_holds(tmp_path, capsys):
    """Forensics is for the run that crashed: a file cut mid-way (no summary, a torn last
    chunk) exports every frame of its whole chunks."""
    rec = tmp_path / "run.mcap"
    argv = ["run", "--backend", "sim://?clock=virtual", "--duration", "3", "--record"]
    assert main([*argv, str(rec), "--record-can"]) == 0
    data = rec.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    out = tmp_path / "cut.asc"
    assert main(["export-can", str(cut), str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    frames = list(can.ASCReader(str(out)))
    assert report["rx_frames"] > 1000 and len(frames) == report["rx_frames"] + report["tx_frames"]
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps)
