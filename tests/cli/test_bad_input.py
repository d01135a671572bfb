"""Bad input on the real command line: exit 2 and one stderr line naming the key or argument.

Issue 14: a refused or failed operation never exits 0, and the reason is on stderr (one
line), not only in a JSON report or the run's stats.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from continuum_wrench.cli import main


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_run_refuses_a_pose_outside_the_bend_limit_before_starting(capsys, tmp_path):
    stats = tmp_path / "stats.json"
    argv = ["run", "--backend", "sim://", "--psi-deg", "-30,0,60,0,50,150", "--duration", "1"]
    assert main([*argv, "--stats-json", str(stats), "--cpu", "none"]) == 2
    line = _one_line(capsys)
    assert "--psi-deg" in line and "bend limit of 90.000 deg" in line, line
    assert not stats.exists()  # refused before the run started


def test_run_refuses_a_pose_outside_the_actuator_window(capsys):
    # within every bend limit, but bending all three segments by 90 deg needs 14 mm > 10 mm
    assert main(["run", "--psi-deg", "0,0,0,0,0,0", "--duration", "1", "--cpu", "none"]) == 2
    line = _one_line(capsys)
    assert "--psi-deg" in line and "position window" in line, line


def test_move_refuses_a_pose_outside_the_bend_limit_before_starting(capsys):
    assert main(["move", "--psi-deg", "-30,0,60,0,50,150", "--cpu", "none"]) == 2
    line = _one_line(capsys)
    assert line.startswith("continuum-wrench move: error: --psi-deg") and "bend limit" in line


BAD_NUMBERS = [
    (["probe", "--backend", "sim://", "--seconds", v], "--seconds")
    for v in ("-1", "0", "nan", "inf")
] + [
    (["run", "--duration", "1e300"], "--duration"),
    (["run", "--duration", "-1"], "--duration"),
    (["run", "--move-duration", "nan"], "--move-duration"),
    (["run", "--stale-after-s", "-inf"], "--stale-after-s"),
    (["move", "--psi-deg", "90,0,90,0,90,0", "--duration", "inf"], "--duration"),
    (["move", "--psi-deg", "90,0,90,0,90,0", "--speed", "-5"], "--speed"),
    (["move", "--psi-deg", "90,0,90,0,90,0", "--speed", "nan"], "--speed"),
    (["sim", "serve", "--serial", "--seconds", "-2"], "--seconds"),
    (["sim", "serve", "--serial", "--segments", "0"], "--segments"),
    (["sim", "serve", "--serial", "--baud", "-9600"], "--baud"),
    (["sim", "serve", "--serial", "--seed", "-1"], "--seed"),
    (["replay", "x.mcap", "--speed", "inf"], "--speed"),
    (["replay", "x.mcap", "--speed", "0"], "--speed"),
    (["study", "fidelity", "--out", "x", "--seed", "-3"], "--seed"),
    (["study", "fidelity", "--out", "x", "--max-load-g", "nan"], "--max-load-g"),
    (["index", "design", "--out", "x", "--delta-deg", "nan"], "--delta-deg"),
    (["index", "map", "--out", "x", "--x-range-deg", "0,1,1e9"], "--x-range-deg"),
    (["index", "at", "--psi-deg", "60,-45,30,0,10,150", "--length-unit", "-1"], "--length-unit"),
    (["estimate", "--psi-deg", "90,0", "--tau-n", "0,0,0", "--prior", "nan"], "--prior"),
]


@pytest.mark.parametrize(("argv", "name"), BAD_NUMBERS)
def test_bad_numbers_exit_2_naming_the_argument(capsys, argv, name):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    line = _one_line(capsys)
    assert f"argument {name}" in line, line


def test_probe_nan_seconds_prints_no_report(capsys):
    with pytest.raises(SystemExit):
        main(["probe", "--backend", "sim://", "--seconds", "-1", "--json"])
    out = capsys.readouterr()
    assert out.out == "" and "NaN" not in out.err


def test_move_too_fast_says_why_on_stderr(capsys):
    assert main(["move", "--psi-deg", "80,0,90,0,90,0", "--speed", "1e6", "--cpu", "none"]) == 2
    line = _one_line(capsys)
    assert line.startswith("continuum-wrench move: error:") and "velocity limit" in line, line


def test_string_gain_in_a_calibration_names_key_and_index(capsys, tmp_path):
    cal = tmp_path / "cal.toml"
    cal.write_text('[load_cells]\ngain_n_per_count = ["a", 1, 1, 1, 1, 1, 1, 1, 1]\n')
    assert main(["probe", "--backend", "sim://", "--seconds", "1", "--calibration", str(cal)]) == 2
    line = _one_line(capsys)
    assert "[load_cells] gain_n_per_count[0]" in line and "'a'" in line, line


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ("[encoder]\npitch_m = -1.0\n", "pitch_m"),
        ("[encoder]\nzero_counts = [0, 0]\n", "zero_counts has 2 values"),
        ("[load_cells]\noffset_counts = nan\n", "offset_counts"),
        ("[load_cells]\ntare_n = [1, 2, 3, 4, 5, 6, 7, 8, true]\n", "tare_n[8]"),
        ("[load_cells]\ngain_n_per_count = 0\n", "gain_n_per_count"),
        ("[kinematics]\nkappa = 1e400\ntheta_c_deg = 0\n", "kappa"),
        ("load_cells = 3\n", "[load_cells] must be a table"),
    ],
)
def test_bad_calibration_values_name_the_key(capsys, tmp_path, table, needle):
    cal = tmp_path / "cal.toml"
    cal.write_text(table)
    assert main(["run", "--calibration", str(cal), "--duration", "1", "--cpu", "none"]) == 2
    line = _one_line(capsys)
    assert needle in line, line


def _robot_with_segments(n: int) -> str:
    text = resources.files("continuum_wrench.data").joinpath("reference_robot.toml").read_text()
    head, _, rest = text.partition("[[segment]]")
    one = rest.split("[[segment]]")[0]
    return head + ("[[segment]]" + one) * n


@pytest.mark.parametrize("command", ["run", "index"])
def test_a_5000_segment_robot_is_refused_at_load(capsys, tmp_path, command):
    robot = tmp_path / "big.toml"
    robot.write_text(_robot_with_segments(5000))
    if command == "run":
        argv = ["run", "--config", str(robot), "--duration", "1", "--cpu", "none"]
    else:
        argv = ["index", "at", "--psi-deg", "90,0", "--config", str(robot)]
    assert main(argv) == 2
    line = _one_line(capsys)
    assert "[[segment]] has 5000" in line and "at most 16 segments" in line, line


def test_16_segments_still_load(tmp_path):
    from continuum_wrench.estimation import RobotModel

    robot = tmp_path / "r16.toml"
    robot.write_text(_robot_with_segments(16))
    assert RobotModel.from_toml(robot).n_segments == 16


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "rec.mcap"
    assert main(["run", "--duration", "0.3", "--record", str(path), "--cpu", "none"]) == 0
    return path


def test_damaged_schema_text_gives_one_stderr_line(capsys, tmp_path, recording):
    data = bytearray(recording.read_bytes())
    pattern = b"string[] name\nfloat64[] position"  # the JointState msgdef's fields
    at = data.find(pattern)
    assert at >= 0
    data[at : at + len(pattern)] = b"@@garbage ### !!".ljust(len(pattern), b"%")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(["replay", str(bad), "--json"]) == 2
    line = _one_line(capsys)
    assert "does not parse" in line and "JointState" in line, line


def test_a_backbone_force_past_any_backbones_strength_is_refused_not_a_nan_wrench(capsys):
    tau = ",".join(["1e308"] + ["0"] * 8)
    assert main(["estimate", "--psi-deg", "60,-45,30,0,10,150", "--tau-n", tau]) == 2
    line = _one_line(capsys)
    assert "--tau-n" in line and "1e+308" in line, line


def test_a_bench_run_that_a_fault_stops_exits_3_naming_the_fault(tmp_path, capsys):
    """Ran and failed (3), not a bad argument (2): the board faults during the first move."""
    scenario = tmp_path / "fault.toml"
    scenario.write_text(
        "[faults]\nactuator_fault_at_s = 1.0\nactuator_fault_index = 4\n"
        'actuator_fault_code = "DRIVER"\n'
    )
    argv = ["bench", "run", "--backend", "sim://", "--scenario", str(scenario)]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 3
    line = _one_line(capsys)
    # the injected DRIVER fault, or on a loaded machine the board's watchdog before it
    assert "move aborted" in line and "fault" in line.lower(), line


HUGE = "1" + "0" * 400  # a whole number too large for a float


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (["sim", "serve", "--serial", "--segments", HUGE], "--segments"),
        (["sim", "serve", "--serial", "--baud", HUGE], "--baud"),
    ],
)
def test_a_whole_number_too_large_for_a_float_is_refused_naming_the_option(capsys, argv, name):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert f"argument {name}" in _one_line(capsys)


def test_a_scenario_number_too_large_for_a_float_is_refused_naming_the_key(tmp_path, capsys):
    scenario = tmp_path / "big.toml"
    scenario.write_text(f"[faults]\nheartbeat_gap_at_s = 1\nheartbeat_gap_s = {HUGE}\n")
    assert main(["sim", "serve", "--serial", "--scenario", str(scenario), "--seconds", "1"]) == 2
    line = _one_line(capsys)
    assert "heartbeat_gap_s" in line and "401-digit" in line, line
