"""``continuum-wrench teleop``, ``master`` and ``move`` from the command line."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest

from continuum_wrench.cli import main
from continuum_wrench.teleop.protocol import write_key

RELAXED_SCENARIO = """\
[plant]
corrected = false
gravity = false

[device]
host_heartbeat_timeout_s = 2.0
sample_period_s = 0.002
"""

RELAXED_TELEOP = """\
[link]
staleness_limit_s = 5.0
link_timeout_s = 10.0

[safety]
command_timeout_s = 5.0
"""

SCRIPT = """\
rate_hz = 200.0

[[phase]]
kind = "idle"            # the service starts and moves to its start pose meanwhile
duration_s = 4.0

[[phase]]
kind = "hold"
duration_s = 0.5

[[phase]]
kind = "circle"
radius_m = 0.004
period_s = 1.5

[[phase]]
kind = "hold"
duration_s = 0.5
"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_key_file_readable_by_others_is_refused(tmp_path, capsys):
    key = tmp_path / "open.key"
    write_key(key)
    os.chmod(key, 0o644)
    rc = main(["teleop", "--backend", "sim://", "--key", str(key)])
    err = capsys.readouterr().err
    assert rc == 2 and str(key) in err and "chmod 600" in err
    rc = main(["master", "--connect", "127.0.0.1:1", "--key", str(key), "--keyboard"])
    assert rc == 2 and "chmod 600" in capsys.readouterr().err


def test_master_needs_a_script_or_the_keyboard(tmp_path, capsys):
    key = tmp_path / "k.key"
    write_key(key)
    with pytest.raises(SystemExit) as info:
        main(["master", "--connect", "127.0.0.1:1", "--key", str(key)])
    assert info.value.code == 2
    bad = tmp_path / "bad.toml"
    bad.write_text('[[phase]]\nkind = "circle"\nradius_mm = 4\nperiod_s = 1\n')
    rc = main(["master", "--connect", "127.0.0.1:1", "--key", str(key), "--script", str(bad)])
    assert rc == 2 and "radius_mm" in capsys.readouterr().err


@pytest.mark.slow
def test_move_runs_the_service_moves_and_exits(tmp_path, capsys):
    scen = tmp_path / "relaxed.toml"
    scen.write_text(RELAXED_SCENARIO)
    psi = "70,-45,60,0,50,150"
    common = ["move", "--backend", "sim://", "--scenario", str(scen), "--stale-after-s", "2"]
    rc = main([*common, "--psi-deg", psi, "--speed", "8", "--record", str(tmp_path / "m.mcap")])
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and line["done"] and line["faults"] == 0, line
    assert (tmp_path / "m.mcap").stat().st_size > 0
    # too fast for the actuators: refused, not clipped
    rc = main([*common, "--psi-deg", psi, "--speed", "50"])
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 2 and not line["done"] and "velocity limit" in line["error"]
    # outside the bend limits: refused before anything moves
    rc = main([*common, "--psi-deg", "-10,0,90,0,90,0"])
    assert rc == 2 and "bend limit" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*common, "--psi-deg", psi, "--speed", "5", "--duration", "2"])


@pytest.mark.slow
def test_teleop_service_and_reference_master(tmp_path, capsys):
    key = tmp_path / "teleop.key"
    write_key(key)
    (tmp_path / "relaxed.toml").write_text(RELAXED_SCENARIO)
    (tmp_path / "teleop.toml").write_text(RELAXED_TELEOP)
    (tmp_path / "circle.toml").write_text(SCRIPT)
    port = _free_port()
    service = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "continuum_wrench",
            "teleop",
            "--backend",
            "sim://",
            "--key",
            str(key),
            "--listen",
            f"127.0.0.1:{port}",
            "--enable",
            "--psi-deg",
            "70,-45,60,0,50,150",
            "--move-duration",
            "1.0",
            "--duration",
            "9",
            "--scenario",
            str(tmp_path / "relaxed.toml"),
            "--teleop-config",
            str(tmp_path / "teleop.toml"),
            "--stale-after-s",
            "2",
            "--record",
            str(tmp_path / "t.mcap"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    try:
        rc = main(
            [
                "master",
                "--connect",
                f"127.0.0.1:{port}",
                "--key",
                str(key),
                "--script",
                str(tmp_path / "circle.toml"),
                "--json",
            ]
        )
        out = capsys.readouterr().out.strip().splitlines()
        out_s, err_s = service.communicate(timeout=60)
    finally:
        if service.poll() is None:
            service.kill()
    assert rc == 0
    summary = json.loads(out[-1])
    force_lines = [ln for ln in out if ln.startswith("F = [")]
    assert force_lines and any("coupled" in ln for ln in force_lines)
    assert summary["feedback_received"] > 100 and summary["engaged"]
    assert not summary["fault_seen"] and "ENGAGED" in summary["states_seen_s"]
    assert any(" ENGAGED " in ln for ln in force_lines)  # by name, not "state 2"
    assert service.returncode == 0, err_s
    brief = json.loads(out_s.strip().splitlines()[-1])
    assert brief["faults"] == 0 and brief["teleop"]["counters"]["accepted"] > 300
    from continuum_wrench.logging import open_recording

    with open_recording(tmp_path / "t.mcap") as rec:
        counts = rec.counts
        codes = [r["code"] for _t, _s, r in rec.iter(topics=["/events"])]
    assert counts["/teleop/target"] > 100 and counts["/teleop/feedback"] > 100
    assert "TELEOP_ENGAGED" in codes and "TELEOP_LOCAL_ENABLE" in codes


def test_a_master_without_feedback_exits_3_naming_it(tmp_path, capsys):
    """Nobody listens on the port: the master played its script, heard nothing: not a
    success (it had exited 0)."""
    key = tmp_path / "teleop.key"
    write_key(key)
    script = tmp_path / "s.toml"
    script.write_text('rate_hz = 200.0\n[[phase]]\nkind = "hold"\nduration_s = 0.05\n')
    port = _free_port()
    args = ["--connect", f"127.0.0.1:{port}", "--key", str(key), "--script", str(script)]
    rc = main(["master", *args, "--wait-armed-s", "0.2"])
    err = capsys.readouterr().err
    assert rc == 3 and "no feedback from the robot" in err and f"127.0.0.1:{port}" in err
    assert "in 0.2 s" in err  # it waited --wait-armed-s for ARMED, then played nothing


def test_master_failure_names_a_fault_and_a_session_that_never_engaged():
    from continuum_wrench.teleop.master import master_failure, state_name

    ok = {
        "feedback_received": 50,
        "duration_s": 2.0,
        "states_seen_s": {"ARMED": 0.0, "ENGAGED": 0.5},
        "deadman_pressed": True,
        "engaged": True,
        "fault_seen": False,
    }
    assert master_failure(ok, "h:1") is None
    fault = {**ok, "states_seen_s": {"ARMED": 0.0, "FAULT": 0.3}, "fault_seen": True}
    assert "reported FAULT" in master_failure(fault, "h:1") and "FAULT at 0.3 s" in (
        master_failure(fault, "h:1") or ""
    )
    never = {**ok, "states_seen_s": {"DISABLED": 0.0}, "engaged": False}
    assert "never engaged" in (master_failure(never, "h:1") or "")
    unarmed = {**never, "ready_s": None, "ready_timeout_s": 30.0}
    assert "did not report ARMED within 30 s (states seen: DISABLED at 0 s)" in (
        master_failure(unarmed, "h:1") or ""
    )
    idle = {**never, "deadman_pressed": False}  # a script that never presses: not a failure
    assert master_failure(idle, "h:1") is None
    assert [state_name(v) for v in (0, 1, 2, 3, 4, 9)] == [
        "DISABLED",
        "ARMED",
        "ENGAGED",
        "HOLD",
        "FAULT",
        "UNKNOWN(9)",
    ]


@pytest.mark.slow
def test_a_session_on_a_faulted_board_fails_on_both_ends(tmp_path, capsys):
    """The board has a fault latched from its start: the teleop start fails (exit 3, the
    line names the fault) and the master sees FAULT by name and exits 3 (both had exited 0
    with the master printing "state 4")."""
    key = tmp_path / "teleop.key"
    write_key(key)
    (tmp_path / "fault.toml").write_text(
        RELAXED_SCENARIO
        + "\n[faults]\nactuator_fault_at_s = 0.0\nactuator_fault_index = 4\n"
        + 'actuator_fault_code = "DRIVER"\n'
    )
    (tmp_path / "circle.toml").write_text(SCRIPT)
    port = _free_port()
    service = subprocess.Popen(
        [
            *(sys.executable, "-m", "continuum_wrench", "teleop", "--backend", "sim://"),
            *("--key", str(key), "--listen", f"127.0.0.1:{port}", "--enable"),
            *("--psi-deg", "70,-45,60,0,50,150", "--duration", "4"),
            *("--scenario", str(tmp_path / "fault.toml")),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    try:
        args = ["--connect", f"127.0.0.1:{port}", "--key", str(key)]
        rc = main(["master", *args, "--script", str(tmp_path / "circle.toml"), "--json"])
        out, err = capsys.readouterr()
        _out_s, err_s = service.communicate(timeout=60)
    finally:
        if service.poll() is None:
            service.kill()
    assert rc == 3 and "the robot reported FAULT" in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["fault_seen"] and not summary["engaged"] and summary["ready_s"] is None
    assert any(" FAULT " in ln for ln in out.splitlines() if ln.startswith("F = ["))
    assert service.returncode == 3, err_s
    line = err_s.strip().splitlines()[-1]
    assert "the teleop start failed" in line and "DRIVER" in line
