"""The ``run`` and ``replay`` sub-commands: arguments, packaged scenario, errors -> exit 2."""

from __future__ import annotations

import json

import pytest

from continuum_wrench.cli import main
from continuum_wrench.logging import open_recording


@pytest.mark.slow
def test_run_with_the_packaged_demo_scenario_then_replay_it(tmp_path, capsys):
    rec, stats, re = tmp_path / "demo.mcap", tmp_path / "stats.json", tmp_path / "re.mcap"
    code = main(
        [
            "run",
            "--backend",
            "sim+serial://",
            "--duration",
            "1",
            "--scenario",
            "demo",
            "--record",
            str(rec),
            "--stats-json",
            str(stats),
        ]
    )
    assert code == 0, capsys.readouterr().err
    summary = json.loads(stats.read_text())
    for key in ("samples", "gaps", "latency_us", "cpu_s", "sink_drops"):
        assert key in summary
    assert set(summary["latency_us"]) >= {"p50", "p99", "max"}
    assert summary["wire_latency_us"] is None  # a serial byte stream has no frame stamps
    with open_recording(rec) as r:
        assert "mass_g = 25.0" in r.attachments["scenario.toml"].decode()
        assert r.info.run_params["scenario"] == "demo"
        assert r.counts["/wrench/estimate"] == summary["samples"]
    capsys.readouterr()
    assert main(["replay", str(rec), "--json", "--out", str(re), "--speed", "max"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["samples"] == summary["samples"] == out["bit_exact"] == out["compared"]


def test_replay_of_a_malformed_file_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("continuum-wrench replay: error:") and "Traceback" not in err
    assert main(["replay", str(tmp_path / "missing.mcap")]) == 2
    assert "not found" in capsys.readouterr().err


def test_replay_needs_the_raw_channels(tmp_path, capsys):
    from continuum_wrench.logging import McapRecorder

    only = tmp_path / "only.mcap"
    with McapRecorder(only) as r:
        r.publish("/wrench/estimate", 1_000, {"force_n": [0, 0, 0], "torque_nm": [0, 0, 0]})
    assert main(["replay", str(only)]) == 2
    err = capsys.readouterr().err
    assert "missing required topics" in err and "/loadcell/raw" in err


def test_moving_a_real_rig_needs_enable_motion(capsys):
    code = main(["run", "--backend", "can://virtual/none", "--psi-deg", "70,-45,60,0,50,150"])
    assert code == 2
    assert "--enable-motion" in capsys.readouterr().err


def test_bad_arguments_are_rejected(tmp_path, capsys):
    assert main(["run", "--scenario", str(tmp_path / "nope.toml"), "--duration", "1"]) == 2
    assert "cannot read scenario" in capsys.readouterr().err
    assert main(["run", "--psi-deg", "1,2,3", "--duration", "1"]) == 2
    assert "needs 6 values" in capsys.readouterr().err
