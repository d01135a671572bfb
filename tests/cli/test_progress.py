"""The one progress helper (continuum_wrench.progress): plain lines off a terminal on an
injected clock (no sleeping), nothing with quiet, the rich bar on a pseudo-terminal."""

from __future__ import annotations

import io
import os
import pty
import select
import time

from continuum_wrench.progress import Progress, format_duration


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _lines(stream: io.StringIO) -> list[str]:
    text = stream.getvalue()
    assert "\r" not in text and "\x1b" not in text  # plain lines only, never redrawn
    return text.splitlines()


def test_plain_lines_follow_the_rarer_of_five_seconds_and_ten_percent():
    clock, out = Clock(), io.StringIO()
    p = Progress("bench", 100, unit="loads", stream=out, clock=clock)
    assert not p.terminal
    p.note("moving")
    clock.t += 2.0
    p.advance(text="load 1")
    assert _lines(out) == []  # 1 % in 2 s: neither rule yet
    for _ in range(9):
        clock.t += 0.1
        p.advance()
    (first,) = _lines(out)  # 10 %: the first ETA (the first line takes either rule)
    assert first.startswith("bench: 10/100 loads (10 %)") and first.endswith("load 1")
    assert "ETA 0:26" in first  # 10 loads in 2.9 s: 90 more take 26.1 s
    for _ in range(20):  # 20 % more within 4 s: the 5 s rule is the rarer, no line
        clock.t += 0.2
        p.advance()
    assert len(_lines(out)) == 1
    clock.t += 1.0  # 5 s since the last line and 20 % more: a line
    p.advance()
    assert len(_lines(out)) == 2
    assert _lines(out)[-1].startswith("bench: 31/100 loads (31 %)")
    for _ in range(9):  # a minute per step: the 10 % rule is the rarer
        clock.t += 60.0
        p.advance()
    assert len(_lines(out)) == 2  # 9 % more: none yet
    clock.t += 60.0
    p.advance()
    assert len(_lines(out)) == 3
    last = _lines(out)[-1]
    assert last.startswith("bench: 41/100 loads (41 %)")
    assert p.eta_s() == 59 * (clock.t - 100.0) / 41  # the mean rate so far
    assert f"ETA {format_duration(p.eta_s())}" in last
    p.close()
    assert _lines(out)[-1].startswith("bench: 41/100 loads (41 %)")
    assert _lines(out)[-1].endswith("done")
    p.close()  # once only
    assert len(_lines(out)) == 4


def test_an_unknown_total_gives_lines_by_time_and_a_failed_run_no_last_line():
    clock, out = Clock(), io.StringIO()
    try:
        with Progress("calibrate", unit="fits", stream=out, clock=clock) as p:
            clock.t += 3.0
            p.advance()
            assert _lines(out) == []
            clock.t += 2.0
            p.advance()
            raise KeyError("x")
    except KeyError:
        pass
    (line,) = _lines(out)  # no "done" line: the caller's error line says why
    assert line.startswith("calibrate: 2 fits,") and "ETA ?" in line


def test_quiet_writes_nothing():
    clock, out = Clock(), io.StringIO()
    with Progress("replay", 10, stream=out, clock=clock, quiet=True) as p:
        for _ in range(10):
            clock.t += 10.0
            p.advance()
    assert out.getvalue() == ""


def test_durations():
    assert format_duration(0.25) == "0.2 s"
    assert format_duration(4.4) == "4 s"
    assert format_duration(75.2) == "1:15"
    assert format_duration(3725) == "1:02:05"
    assert format_duration(float("inf")) == "?"


def _read_all(fd: int, until: float) -> bytes:
    data = b""
    while time.monotonic() < until:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if not ready:
            break
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # the other side closed
            break
        if not chunk:
            break
        data += chunk
    return data


def test_on_a_terminal_it_is_a_bar_with_count_rate_and_eta():
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", encoding="utf-8", closefd=False) as tty:
            p = Progress("replay", 40, unit="messages", stream=tty)
            assert p.terminal  # decided from the stream, as for stderr
            for _ in range(40):
                p.advance(text="reading")
            p.close()
            tty.flush()
        text = _read_all(master, time.monotonic() + 10.0).decode("utf-8", "replace")
    finally:
        os.close(master)
        os.close(slave)
    assert "\x1b[" in text  # drawn in place with escape sequences...
    assert "━" in text  # ...as a bar
    assert "replay: reading" in text and "40/40" in text and "ETA" in text
    assert "messages/s" in text
    assert "elapsed" not in text  # not the plain-line form


def test_a_command_draws_the_bar_on_a_terminal_stderr_and_keeps_stdout_json(tmp_path):
    """``study`` in a child process, its stderr a pseudo-terminal, its stdout a pipe."""
    import json
    import subprocess
    import sys

    master, slave = pty.openpty()
    args = ["study", "fidelity", "--quick", "--configs", "2", "--loads-per-config", "1",
            "--no-bench", "--truths", "arc", "--out", str(tmp_path), "--json"]  # fmt: skip
    try:
        child = subprocess.Popen(
            [sys.executable, "-m", "continuum_wrench", *args],
            stdout=subprocess.PIPE,
            stderr=slave,
            env={**os.environ, "COLUMNS": "120"},
        )
        os.close(slave)
        chunks = []
        while child.poll() is None:
            chunks.append(_read_all(master, time.monotonic() + 1.0))
        chunks.append(_read_all(master, time.monotonic() + 1.0))
        out = child.stdout.read() if child.stdout else b""
    finally:
        os.close(master)
    assert child.returncode == 0
    # stdout: the JSON, nothing else
    assert json.loads(out)["first_order"]["grid"]["n_configs"] == 2
    text = b"".join(chunks).decode("utf-8", "replace")
    assert "━" in text and "4/4" in text and "ETA" in text and "configurations/s" in text
    assert "study: 1/4 configurations" not in text  # not the plain lines
