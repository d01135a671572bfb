"""The loop's CPU placement (``host.cpu``): parsing, validation, pinning and restoring.

Pinning is checked on real threads and on the real simulated board's child process (its
threads' affinity read back from the kernel).
"""

from __future__ import annotations

import asyncio
import os
import re
import threading

import pytest

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.cli import main
from continuum_wrench.errors import BadValueError
from continuum_wrench.host import children
from continuum_wrench.host.cpu import (
    check_cpu,
    children_of,
    helper_cpus,
    leave_loop_cpu,
    parse_cpu,
    place_loop,
)
from tests.waiting import wait_until

AFFINITY = hasattr(os, "sched_getaffinity")
ALLOWED = frozenset(os.sched_getaffinity(0)) if AFFINITY else frozenset()
needs_two = pytest.mark.skipif(len(ALLOWED) < 2, reason="needs two usable CPUs")


@pytest.mark.parametrize(
    ("text", "want"),
    [("auto", "auto"), ("AUTO", "auto"), ("none", None), (" 3 ", 3), ("0", 0), (None, None)],
)
def test_parse_cpu(text, want):
    assert parse_cpu(text) == want


@pytest.mark.parametrize("text", ["x", "-1", "1.5", "", "cpu1"])
def test_parse_cpu_rejects_what_is_no_cpu(text):
    with pytest.raises(BadValueError, match="loop CPU"):
        parse_cpu(text)


@pytest.mark.skipif(not AFFINITY, reason="no affinity calls on this platform")
def test_a_cpu_the_process_may_not_use_is_refused_with_the_allowed_ones():
    bad = max(ALLOWED) + 1
    allowed = re.escape(str(sorted(ALLOWED)))
    with pytest.raises(BadValueError, match=rf"loop CPU {bad} is not one .*{allowed}"):
        check_cpu(bad)
    with pytest.raises(BadValueError):
        with place_loop(bad):
            pass


def _board_threads_affinity() -> dict[int, frozenset[int]]:
    """Affinity of every thread of the fork server and its children (ones exiting skipped)."""
    server = children.server_pid()
    assert server is not None
    out = {}
    for pid in [server, *children_of(server)]:
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                out[int(tid)] = frozenset(os.sched_getaffinity(int(tid)))
            except OSError:
                continue
    return out


@needs_two
def test_the_loop_thread_gets_a_cpu_and_the_board_the_others_then_all_is_restored():
    release = threading.Event()
    waiting = threading.Thread(target=release.wait)
    waiting.start()

    async def scenario() -> None:
        first = open_backend("sim://")
        await first.open()  # a board (and fork server) that exists before the placement
        try:
            before = _board_threads_affinity()
            assert set(before.values()) == {ALLOWED}
            with place_loop("auto") as placement:
                assert placement is not None
                loop_cpu = max(ALLOWED)
                assert placement.loop_cpu == loop_cpu
                assert os.sched_getaffinity(0) == {loop_cpu}
                assert helper_cpus() == ALLOWED - {loop_cpu}
                # threads the loop starts inherit its CPU
                seen: list[set[int]] = []
                t = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))
                t.start()
                t.join()
                assert seen == [{loop_cpu}]
                # a helper thread (a sink's writer) leaves the loop's CPU for all of them
                t = threading.Thread(
                    target=lambda: (leave_loop_cpu(), seen.append(os.sched_getaffinity(0)))
                )
                t.start()
                t.join()
                assert seen[1] == ALLOWED
                # a thread that was there before is left where it was
                assert os.sched_getaffinity(waiting.native_id) == ALLOWED
                # the board that was there, and one started now, run on the other CPUs
                second = open_backend("sim://")
                await second.open()
                try:
                    during = _board_threads_affinity()
                    assert len(during) > len(before)  # the second board's threads too
                    assert set(during.values()) == {ALLOWED - {loop_cpu}}
                    sample = await second.read_sample()
                    assert sample.counts.shape == (9,)
                finally:
                    await second.close()
            assert os.sched_getaffinity(0) == ALLOWED
            assert os.sched_getaffinity(waiting.native_id) == ALLOWED
            assert helper_cpus() is None
            assert set(_board_threads_affinity().values()) == {ALLOWED}
        finally:
            await first.close()

    try:
        asyncio.run(scenario())
    finally:
        release.set()
        waiting.join()


@needs_two
def test_none_pins_nothing_and_a_second_placement_in_the_process_stays_unpinned():
    with place_loop(None) as p:
        assert p is None and os.sched_getaffinity(0) == ALLOWED
    with place_loop("auto") as outer:
        assert outer is not None
        with place_loop("auto") as inner:  # auto: unpinned, the first run keeps its CPU
            assert inner is None
        with pytest.raises(BadValueError, match="another run"):
            with place_loop(min(ALLOWED)):
                pass
        assert os.sched_getaffinity(0) == {outer.loop_cpu}
    assert os.sched_getaffinity(0) == ALLOWED


def test_cli_rejects_a_bad_cpu_before_opening_anything(tmp_path, capsys):
    rec = tmp_path / "never.mcap"
    with pytest.raises(SystemExit) as exc:  # argparse's usage error
        main(["run", "--cpu", "two", "--duration", "1", "--record", str(rec)])
    assert exc.value.code == 2
    assert "argument --cpu: loop CPU: 'two' is not a CPU number" in capsys.readouterr().err
    if AFFINITY:
        bad = max(ALLOWED) + 1
        assert main(["run", "--cpu", str(bad), "--duration", "1", "--record", str(rec)]) == 2
        assert f"loop CPU {bad} is not one this process may use" in capsys.readouterr().err
    assert not rec.exists()  # refused before the recording (or anything) was opened


@needs_two
def test_an_explicit_cpu_while_another_run_is_pinned_is_refused_before_opening(tmp_path):
    from continuum_wrench.daq.runner import RunOptions, run_service

    rec = tmp_path / "never.mcap"
    with place_loop("auto"):
        with pytest.raises(BadValueError, match="another run in this process"):
            asyncio.run(
                run_service(RunOptions(duration_s=1, record_path=rec, status=False, loop_cpu=0))
            )
    assert not rec.exists()


@needs_two
def test_a_recording_started_during_the_run_does_not_write_from_the_loop_cpu(tmp_path):
    from continuum_wrench.daq.rig import Rig, RigOptions

    rig = Rig(RigOptions())  # the rig wires the recorder's on_thread_start hook
    with place_loop("auto") as placement:
        assert placement is not None
        rec = rig.recorder(tmp_path / "r.mcap")
        try:
            writers = [t for t in threading.enumerate() if t.name == "mcap-file"]
            assert writers
            for t in writers:  # the thread moves itself first thing
                wait_until(
                    lambda t=t: os.sched_getaffinity(t.native_id) == ALLOWED,
                    f"the writer thread to move to CPUs {sorted(ALLOWED)}",
                )
        finally:
            rec.close()
