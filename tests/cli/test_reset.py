"""``continuum-wrench reset`` end to end on a ``sim serve --serial`` board behind a real pty.

The board latches an actuator fault (DRIVER) at its start (the scenario's [faults] plan);
then: ``reset`` reports it (exit 3, naming ``--clear``), a move is refused, ``reset --clear``
clears it (exit 0), ``reset`` finds nothing latched (exit 0) and a move runs (exit 0).

The board runs on the host's clock (``sim serve --clock virtual``, the port opened with
``?clock=virtual``): each command is a new host of the same board, and the run's move
gives the same samples on a quiet or a loaded machine. Its watchdog is also relaxed to
2 s and it samples at 500 Hz (the board's 50 ms watchdog is tested in tests/sim_devices).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator

import pytest

SCENARIO = """\
[device]
host_heartbeat_timeout_s = 2.0
sample_period_s = 0.002

[faults]
actuator_fault_at_s = 0.0
actuator_fault_index = 4
actuator_fault_code = "DRIVER"
"""
PSI = "70,-45,60,0,50,150"


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "continuum_wrench", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


@contextlib.contextmanager
def _served_board(*args: str) -> Iterator[str]:
    """``sim serve --serial --clock virtual`` behind a pty, with ``args``: its URL."""
    cmd = [sys.executable, "-m", "continuum_wrench", "sim", "serve", "--serial"]
    server = subprocess.Popen(
        [*cmd, *args, "--seconds", "300", "--clock", "virtual"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        path = server.stdout.readline().strip()
        assert path.startswith("/dev/pts/"), server.stderr.read()
        yield f"serial://{path}?clock=virtual"
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.fixture
def board(tmp_path):
    """A simulated board behind a pty, with a fault latched at its start: its URL."""
    scenario = tmp_path / "fault.toml"
    scenario.write_text(SCENARIO)
    with _served_board("--scenario", str(scenario)) as url:
        yield url


@pytest.mark.slow
def test_reset_reports_clears_and_a_move_then_runs(board, tmp_path):
    url = board
    r = _cli("reset", "--backend", url, "--json")
    assert r.returncode == 3, r.stderr
    assert json.loads(r.stdout) == {"state": "FAULT", "fault": "DRIVER", "cleared": False}
    assert f"continuum-wrench reset --backend {url} --clear" in r.stderr  # the fix, named
    assert len(r.stderr.strip().splitlines()) == 1

    r = _cli("run", "--backend", url, "--enable-motion", "--psi-deg", PSI, "--duration", "1")
    assert r.returncode != 0 and "DRIVER" in r.stderr  # refused: the fault is latched
    port = url.split("?")[0]
    assert f"continuum-wrench reset --backend {port}?" in r.stderr  # ... naming the command
    assert "clock=virtual" in r.stderr
    assert "--clear" in r.stderr and "reset_fault()" not in r.stderr

    r = _cli("reset", "--backend", url)  # a refused run cleared nothing
    assert r.returncode == 3 and "fault DRIVER latched" in r.stdout

    r = _cli("reset", "--backend", url, "--clear", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"state": "DISABLED", "fault": "DRIVER", "cleared": True}

    r = _cli("reset", "--backend", url)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"{url}: board DISABLED, no fault latched"
    r = _cli("reset", "--backend", url, "--clear", "--json")  # nothing to clear: fine
    assert r.returncode == 0 and json.loads(r.stdout)["fault"] is None

    stats = tmp_path / "stats.json"
    r = _cli(
        "run",
        "--backend",
        url,
        "--enable-motion",
        "--psi-deg",
        PSI,
        "--move-duration",
        "1",
        "--duration",
        "2",
        "--stale-after-s",
        "0.5",
        "--stats-json",
        str(stats),
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(stats.read_text())
    assert s["move_error"] is None and s["failure"] is None and s["faults"] == 0


def test_reset_of_a_backend_that_cannot_be_opened_is_refused_with_2():
    r = _cli("reset", "--backend", "serial:///dev/no-such-port")
    assert r.returncode == 2 and "no-such-port" in r.stderr


def test_a_host_that_dies_with_motion_enabled_leaves_a_latched_fault(tmp_path):
    """A board on the host's clock stands still between hosts, so its watchdog cannot see
    a host that died with motion enabled: the next host's first grant latches
    HOST_HEARTBEAT_LOST, as a real board would have; ``reset --clear`` clears it."""
    with _served_board() as url:
        dies = (
            "import asyncio, os\n"
            "from continuum_wrench.actuation.registry import open_backend\n"
            "async def main():\n"
            f"    b = open_backend({url!r})\n"
            "    await b.open()\n"
            "    await b.enable()\n"
            "    os._exit(0)  # gone without a word, motion enabled\n"
            "asyncio.run(main())\n"
        )
        host = subprocess.run([sys.executable, "-c", dies], capture_output=True, text=True)
        assert host.returncode == 0, host.stderr
        r = _cli("reset", "--backend", url, "--json")
        assert r.returncode == 3, r.stderr
        assert json.loads(r.stdout) == {
            "state": "FAULT",
            "fault": "HOST_HEARTBEAT_LOST",
            "cleared": False,
        }
        r = _cli("reset", "--backend", url, "--clear", "--json")
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["cleared"] is True
