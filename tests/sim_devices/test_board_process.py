"""The simulated board in its own process (the default of sim:// and sim+serial://)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tests.waiting import async_wait_until, wait_until

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.errors import BadValueError, UnknownKeyError

SRC = str(Path(__file__).resolve().parents[2] / "src")
G0 = 9.80665


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie of the fork server is reaped by the kernel (SIGCHLD ignored)
    return True


@pytest.mark.parametrize("url", ["sim://", "sim+serial://"])
@pytest.mark.slow
def test_the_board_runs_in_another_process_and_stops_with_the_backend(url):
    async def main():
        async with open_backend(url) as b:
            assert b.emulator is None and b.board is not None
            pid = b.board.pid
            assert pid is not None and pid != os.getpid() and _alive(pid)
            first = await b.read_sample()
            for _ in range(300):
                last = await b.read_sample()
            assert b.stats.gaps == 0 and last.seq - first.seq == 300
            truth = b.simulator.truth()
            assert truth is not None and truth["psi"].shape == (6,)
            b.simulator.set_loads([{"kind": "weight", "mass_g": 10.0, "direction": [0, 1, 0]}])
            for _ in range(20):
                await b.read_sample()
            assert np.allclose(b.simulator.truth()["wrench"][:3], [0.0, 10e-3 * G0, 0.0])
            with pytest.raises(UnknownKeyError, match="mass_kg"):
                b.simulator.set_loads([{"kind": "weight", "mass_kg": 0.01}])
        return pid

    pid = asyncio.run(main())
    wait_until(lambda: not _alive(pid), f"the board's process {pid} to exit after close()")


def test_process_query_key_is_checked_and_process_0_runs_in_this_process():
    with pytest.raises(BadValueError, match="process"):
        open_backend("sim://?process=maybe")

    async def main():
        async with open_backend("sim://?process=0") as b:
            assert b.board is None and b.emulator is not None
            await b.read_sample()

    asyncio.run(main())


@pytest.mark.slow
def test_a_script_without_a_main_guard_is_not_run_again_in_the_board(tmp_path):
    """multiprocessing's spawn/forkserver would re-import the script in the child."""
    marker = tmp_path / "runs.txt"
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import asyncio\n"
        "from continuum_wrench.actuation.registry import open_backend\n"
        f"open({str(marker)!r}, 'a').write('run\\n')\n"
        "async def main():\n"
        "    async with open_backend('sim://') as b:\n"
        "        for _ in range(50):\n"
        "            await b.read_sample()\n"
        "asyncio.run(main())\n"
    )
    env = dict(os.environ, PYTHONPATH=SRC)
    subprocess.run([sys.executable, str(script)], check=True, timeout=120, env=env)
    assert marker.read_text() == "run\n"


@pytest.mark.slow
def test_the_board_exits_when_its_host_is_killed(tmp_path):
    pid_file = tmp_path / "pid"
    script = tmp_path / "host.py"
    script.write_text(
        "import asyncio, time\n"
        "from continuum_wrench.actuation.registry import open_backend\n"
        "async def main():\n"
        "    async with open_backend('sim+serial://') as b:\n"
        f"        open({str(pid_file)!r}, 'w').write(str(b.board.pid))\n"
        "        while True:\n"
        "            await b.read_sample()\n"
        "asyncio.run(main())\n"
    )
    env = dict(os.environ, PYTHONPATH=SRC)
    host = subprocess.Popen([sys.executable, str(script)], env=env)
    try:
        wait_until(
            lambda: pid_file.exists() and pid_file.read_text(),
            "the host script to write its board's pid",
        )
        board = int(pid_file.read_text())
        assert _alive(board)
    finally:
        host.send_signal(signal.SIGKILL)
        host.wait(30)
    wait_until(lambda: not _alive(board), f"the board's process {board} to exit after its host")


def test_plant_query_selects_the_cosserat_truth():
    with pytest.raises(BadValueError, match="plant must be one of"):
        open_backend("sim://?plant=rod")

    async def main():
        async with open_backend("sim://?plant=cosserat&process=0") as b:
            assert type(b.emulator.model.plant).__name__ == "CosseratPlant"
            for _ in range(100):
                await b.read_sample()
            return b.simulator.truth()

    truth = asyncio.run(main())
    # straight and unloaded: gravity pulls the backbones, each segment's three alike
    tau = truth["tau_true_n"]
    assert np.all(np.isfinite(tau)) and np.allclose(tau.reshape(3, 3).std(axis=1), 0, atol=1e-6)


def test_the_boards_bus_is_a_unix_socket_pair_with_no_address():
    import socket

    async def main():
        async with open_backend("sim://") as b:
            await b.read_sample()
            sock = socket.socket(fileno=os.dup(b._bus.fileno()))
            try:
                return sock.family, sock.type, sock.getsockname(), sock.getpeername()
            finally:
                sock.close()

    family, kind, name, peer = asyncio.run(main())
    assert family == socket.AF_UNIX and kind == socket.SOCK_SEQPACKET
    assert name in ("", b"") and peer in ("", b"")  # unnamed: no path anyone could open


@pytest.mark.realtime
@pytest.mark.parametrize("url", ["sim://", "sim://?process=0", "sim+serial://"])
def test_samples_carry_the_links_receive_time_on_the_host_clock(url):
    async def main():
        b = open_backend(url)
        await b.open()
        try:
            # past the samples queued while the link was opened: a sample the host read
            # more than WIRE_STAMP_WINDOW_NS after it arrived has no stamp, by design
            for _ in range(20):
                await b.read_sample()
            return [await b.read_sample() for _ in range(50)]
        finally:
            await b.close()

    samples = asyncio.run(main())
    if url.startswith("sim+serial"):
        assert all(s.wire_ns is None for s in samples)  # a byte stream has no frame stamps
        return
    waits = [s.stamp_ns - s.wire_ns for s in samples]
    # the monotonic clock, as stamp_ns (not the wall clock python-can stamps with)
    assert all(0 <= w < 1_000_000_000 for w in waits)
    assert sorted(s.wire_ns for s in samples) == [s.wire_ns for s in samples]


@pytest.mark.parametrize("url", ["sim://", "sim+serial://"])
def test_an_open_cancelled_while_the_board_starts_leaves_no_board_running(url):
    async def main():
        b = open_backend(url)
        task = asyncio.create_task(b.open())
        await async_wait_until(
            lambda: b.board is not None and b.board.pid is not None,
            "the board's process to start",
            poll_s=0.0005,
        )
        pid = b.board.pid if b.board is not None else None
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return pid, b.board

    pid, board = asyncio.run(main())
    assert pid is not None, "the board's process never started"
    assert board is None  # stopped and released by the cancelled open
    wait_until(lambda: not _alive(pid), f"the stopped board's process {pid} to exit")
