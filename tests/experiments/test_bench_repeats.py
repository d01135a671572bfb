"""A bench run on the virtual clock repeats sample for sample, however busy the machine.

The session's steps (a move, a load, a window) act after the sample that ended the wait
before them (``AcquisitionService.request_turn``), and the simulator hangs a load at the
first tick the host has not granted (``DeviceEmulator.at_host_tick``), not at whatever tick
the board has reached. Before both, two runs of the same plan differed in the 4th digit of
their results (a move 1-3 samples later, a weight a few ticks earlier).
"""

from __future__ import annotations

import threading
import time

import pytest

from continuum_wrench.cli import main
from continuum_wrench.logging import LoadCellRaw, open_recording

PLAN = """
[bench]
loads_g = [30.0]
move_duration_s = 0.5
settle_s = 0.2
load_settle_s = 0.1
window_s = 0.1
[[config]]
name = "C1"
psi_deg = [60.0, -45.0, 30.0, 0.0, 10.0, 150.0]
"""


def _bench(tmp_path, name: str) -> tuple[bytes, list[tuple[int, ...]]]:
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)
    out = tmp_path / name
    args = ["bench", "run", "--plan", str(plan), "--backend", "sim://?clock=virtual"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    with open_recording(out / "bench.mcap") as rec:
        counts = [tuple(r.counts) for _t, _s, r in rec.iter(topics=(LoadCellRaw.topic,))]
    return (out / "results.csv").read_bytes(), counts


@pytest.mark.slow
def test_a_bench_run_repeats_on_a_busy_machine(tmp_path):
    quiet = _bench(tmp_path, "quiet")
    stop = threading.Event()

    def busy() -> None:  # takes the interpreter lock from the loop and the board in turns
        while not stop.is_set():
            end = time.perf_counter() + 0.003
            while time.perf_counter() < end:
                pass
            time.sleep(0.0007)

    threads = [threading.Thread(target=busy, daemon=True) for _ in range(2)]
    for t in threads:
        t.start()
    try:
        loaded = _bench(tmp_path, "loaded")
    finally:
        stop.set()
        for t in threads:
            t.join()
    assert loaded[1] == quiet[1]  # every sample's counts
    assert loaded[0] == quiet[0]  # results.csv, byte for byte
