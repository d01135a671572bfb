"""Real crashes: a recording process killed with SIGKILL, and one that hits a file-size limit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from continuum_wrench.cli import main as cli_main
from continuum_wrench.errors import RecordingError
from continuum_wrench.logging import open_recording, recover

CHILD = Path(__file__).with_name("recording_child.py")


def _spawn(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    return subprocess.Popen(
        [sys.executable, str(CHILD), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_sigkill_mid_recording_then_recover(tmp_path, capsys):
    raw = tmp_path / "killed.mcap"
    proc = _spawn("kill", str(raw))
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    start = time.monotonic()
    stamps: list[int] = []
    while time.monotonic() - start < 1.5:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("stamp "):
            stamps.append(int(line.split()[1]))
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    proc.stdout.close()
    proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert len(stamps) >= 2, "the child never got going"
    last_reported = stamps[-1]

    with pytest.raises(Exception):  # noqa: B017 - the standard reader cannot index it
        from mcap.reader import make_reader

        with open(raw, "rb") as fh:
            make_reader(fh).get_summary().statistics.message_count  # noqa: B018

    out = tmp_path / "recovered.mcap"
    report = recover(raw, out)
    assert not report.was_complete
    assert report.attachments == ["calibration.toml", "robot.toml"]
    assert report.total_messages > 0
    n = report.messages["/wrench/estimate"]
    assert n > 0 and len(set(report.messages.values())) <= 2  # whole cycles, +-1 at a cut
    with open_recording(out) as rec:
        assert rec.complete and rec.counts == report.messages
        assert rec.info.run_params == {"rate_hz": 1000, "backend": "sim://"}
        stamps_saved = [s for _, s, _ in rec.iter(topics=["/wrench/estimate"])]
    assert len(stamps_saved) == n
    # lost at most about a second of what the child had already published
    assert stamps_saved[-1] >= last_reported - 1_000_000_000
    # one message per cycle, the cycle period being 1 ms: count matches the span it covers
    span_cycles = (stamps_saved[-1] - stamps_saved[0]) / 1e6
    assert n >= 0.5 * span_cycles

    assert cli_main(["recover", str(raw), str(tmp_path / "cli.mcap"), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["messages"] == report.messages


def test_file_size_limit_stops_the_recording_and_keeps_written_data(tmp_path):
    raw = tmp_path / "full.mcap"
    proc = _spawn("fsize", str(raw), str(200_000))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert len(result["errors"]) == 1
    assert result["errors"][0].startswith("RecordingStoppedError")
    assert "File too large" in result["errors"][0]
    stats = result["stats"]
    assert stats["failed"] and stats["errors"] >= 1
    assert stats["written"] + stats["errors"] + stats["dropped"] == stats["published"]
    assert raw.stat().st_size <= 200_000
    with open_recording(raw) as rec:
        assert rec.truncated
        n = sum(1 for _ in rec.iter())
        # the record whose write failed may sit in the last chunk that did reach the disk
        assert 0 < n <= stats["written"] + 1
    report = recover(raw, tmp_path / "fixed.mcap")
    assert report.total_messages == n


def test_recover_refuses_its_own_input_and_bad_files(tmp_path, capsys):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"not mcap at all")
    with pytest.raises(RecordingError):
        recover(p, p)
    assert cli_main(["recover", str(p), str(tmp_path / "y.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert not (tmp_path / "y.mcap").exists()
