"""``continuum-wrench probe`` and ``sim serve --serial`` against the simulated rigs."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sim_devices_kit import IDEAL, PRELOAD_N, SpringPlant, run

from continuum_wrench.cli import probe as probe_cli
from continuum_wrench.cli import sim as sim_cli

SIGMA_N = math.hypot(0.5 * 9.80665e-3, 0.005 / math.sqrt(12))
HERE = Path(__file__).parent


@pytest.mark.parametrize("url", ["sim://", "sim+serial://"])
def test_probe_report_no_load(url):
    r = run(probe_cli.probe(url, 0.5, plant_factory=SpringPlant, device_config=IDEAL))
    for key in ("samples", "rate_hz", "gaps", "frame_errors", "channels"):
        assert key in r
    assert r["samples"] > 100 and r["gaps"] == 0 and r["frame_errors"] == 0
    assert r["device_state"] == "DISABLED" and r["backend_state"] == "connected"
    assert len(r["channels"]) == 9
    mean = np.array([c["mean_n"] for c in r["channels"]])
    assert np.all(np.abs(mean - PRELOAD_N) < 6 * SIGMA_N / math.sqrt(r["samples"]) + 1e-9)
    for c in r["channels"]:
        assert c["min_counts"] <= c["mean_counts"] <= c["max_counts"]
        assert 0 < c["std_n"] < 2 * SIGMA_N
    json.dumps(r)


@pytest.mark.parametrize("url", ["sim://", "sim+serial://"])
def test_probe_sees_the_scenario_weight(url):
    extra = [0.0, 0.0, 0.245, 0.0, 0.0, 0.0, 0.0, 0.0, -0.1]  # 25 gf on channel 2
    scenario = {"spring": {"extra_n": extra, "at_s": 0.0}}
    r = run(
        probe_cli.probe(url, 0.5, plant_factory=SpringPlant, device_config=IDEAL, scenario=scenario)
    )
    mean = np.array([c["mean_n"] for c in r["channels"]])
    truth = PRELOAD_N + np.array(extra)
    assert np.all(np.abs(mean - truth) < 6 * SIGMA_N / math.sqrt(r["samples"]) + 1e-9)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    probe_cli.register(sub)
    sim_cli.register(sub)
    return p


def test_probe_parser():
    a = _parser().parse_args(["probe", "--backend", "sim://", "--seconds", "1", "--json"])
    assert a.handler is probe_cli.main and a.json and a.seconds == 1.0


SCRIPT = (
    "import argparse, sys\n"
    "from continuum_wrench.cli import probe, sim\n"
    "p = argparse.ArgumentParser(); sub = p.add_subparsers(dest='command')\n"
    "probe.register(sub); sim.register(sub)\n"
    "a = p.parse_args(sys.argv[1:]); sys.exit(a.handler(a))\n"
)


@pytest.mark.slow
def test_sim_serve_serial_then_probe_over_the_real_port():
    env = {**os.environ, "PYTHONPATH": str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    server = subprocess.Popen(
        [
            sys.executable,
            "-c",
            SCRIPT,
            "sim",
            "serve",
            "--serial",
            "--seconds",
            "60",
            "--plant",
            "sim_devices_kit:SpringPlant",
            # the board on the host's clock: the probe's report is tested, not the machine
            "--clock",
            "virtual",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        path = server.stdout.readline().strip()
        assert path.startswith("/dev/pts/"), server.stderr.read()
        out = subprocess.run(
            [
                sys.executable,
                "-c",
                SCRIPT,
                "probe",
                "--backend",
                f"serial://{path}?clock=virtual",
                "--seconds",
                "1.0",
                "--json",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=30,
            check=True,
        )
        r = json.loads(out.stdout)
        assert r["samples"] > 20 and r["gaps"] == 0 and r["frame_errors"] == 0
        assert r["device_state"] == "DISABLED"
        # a second host on the same board: its ticks count from 0 again (a new session)
        again = subprocess.run(out.args, capture_output=True, text=True, env=env, timeout=30)
        assert again.returncode == 0, again.stderr
        r2 = json.loads(again.stdout)
        assert r2["samples"] > 20 and r2["gaps"] == 0 and r2["frame_errors"] == 0
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert server.returncode == 0
