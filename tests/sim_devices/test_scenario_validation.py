"""A scenario is validated as strictly as a robot file, when it is loaded (issue 14)."""

from __future__ import annotations

import tomllib
from importlib import resources

import pytest

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.cli import main
from continuum_wrench.errors import BadValueError, ConfigError, UnknownKeyError
from continuum_wrench.sim_backend.devices.faults import FaultPlan
from continuum_wrench.sim_backend.scenario import validate_scenario

DEMO = tomllib.loads(
    resources.files("continuum_wrench.data").joinpath("demo_scenario.toml").read_text()
)

#: scenarios the other tests and the packaged data use: all valid
VALID = [
    DEMO,
    {"plant": {"corrected": False, "gravity": False}, "device": {"host_heartbeat_timeout_s": 2.0}},
    {"device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002}},
    {
        "device": {"gain_error_std": 0.0},
        "faults": {"saturated_channels": [7], "saturated_at_s": 0.1},
    },
    {
        "faults": {
            "actuator_fault_at_s": 0.5,
            "actuator_fault_index": 8,
            "actuator_fault_code": "driver",
        }
    },
    {"faults": {"heartbeat_gap_at_s": 0.2, "heartbeat_gap_s": float("inf")}},
    {"faults": {"drop_rate": 0.01, "corrupt_byte_rate": 1e-3, "seed": 3, "disconnect_at_s": 2}},
    {"plant": {"model": "cosserat", "steps_per_segment": 8}, "load": [{"kind": "tissue"}]},
    {"load": [{"kind": "spring", "stiffness_n_m": 300.0, "normal": [0, 0, -1]}]},
]


@pytest.mark.parametrize("scenario", VALID)
def test_valid_scenarios_pass(scenario):
    assert validate_scenario(scenario, 3) == scenario


BAD = [
    ({"faults": {"stuck_channels": [99]}}, BadValueError, r"stuck_channels\[0\] = 99: no such"),
    ({"faults": {"stuck_channels": "3"}}, BadValueError, "stuck_channels = '3'"),
    ({"faults": {"stuck_channels": [1.5]}}, BadValueError, r"stuck_channels\[0\]"),
    ({"faults": {"saturated_channels": [1, 1]}}, BadValueError, "listed twice"),
    (
        {"faults": {"actuator_fault_index": 99, "actuator_fault_at_s": 1.0}},
        BadValueError,
        "actuator_fault_index = 99: no such actuator",
    ),
    ({"faults": {"actuator_fault_index": 2}}, BadValueError, "no effect without actuator_fault"),
    ({"faults": {"stuck_at_s": 1.0}}, BadValueError, "stuck_at_s has no effect"),
    ({"faults": {"drop_rate": 1.5}}, BadValueError, "drop_rate = 1.5"),
    ({"faults": {"drop_rate": "0.1"}}, BadValueError, "drop_rate"),
    ({"faults": {"disconnect_at_s": -1}}, BadValueError, "disconnect_at_s"),
    ({"faults": {"heartbeat_gap_at_s": 1, "heartbeat_gap_s": 0}}, BadValueError, "heartbeat_gap_s"),
    ({"faults": {"actuator_fault_at_s": 1, "actuator_fault_code": "oops"}}, BadValueError, "code"),
    ({"faults": {"stuck_chanels": [1]}}, UnknownKeyError, "stuck_channels"),
    ({"device": {"sample_period_s": -1.0}}, BadValueError, "sample_period_s"),
    ({"device": {"feedback_every": 2.5}}, BadValueError, "feedback_every"),
    ({"device": {"counts_per_n": "200"}}, BadValueError, "counts_per_n"),
    ({"device": {"n_segments": 2}}, BadValueError, "n_segments = 2 does nothing"),
    ({"device": {"travel_mm": 12}}, UnknownKeyError, "travel_m"),
    ({"bogus": {"x": 1}}, UnknownKeyError, r"\[bogus\]"),
    ({"faults": [1, 2]}, BadValueError, r"\[faults\] must be a table"),
    ({"load": {"kind": "weight"}}, BadValueError, r"\[load\] must be an array"),
    ({"plant": {"gravity": "yes"}}, BadValueError, "gravity"),
    ({"plant": {"friction_static_n": 0.001, "friction_coulomb_n": 0.002}}, BadValueError, "static"),
    ({"plant": {"model": "fem"}}, BadValueError, "model"),
    ({"plant": {"poisson_ratio": 0.3}}, UnknownKeyError, "poisson_ratio"),
    ({"load": [{"kind": "weight", "mass_g": 10, "start_s": -1}]}, BadValueError, "start_s"),
]


@pytest.mark.parametrize(("scenario", "error", "match"), BAD)
def test_bad_scenarios_are_refused_by_name(scenario, error, match):
    with pytest.raises(error, match=match):
        validate_scenario(scenario, 3, name="demo.toml")


def test_message_names_the_file_table_and_key():
    with pytest.raises(ConfigError) as info:
        validate_scenario({"faults": {"stuck_channels": [99]}}, 3, name="demo.toml")
    assert str(info.value) == (
        "scenario demo.toml: [faults] stuck_channels[0] = 99: no such load-cell channel (0..8)"
    )


def test_channel_range_follows_the_segment_count():
    validate_scenario({"faults": {"stuck_channels": [5]}}, 2, plant=False)
    with pytest.raises(BadValueError, match=r"\(0\.\.2\)"):
        validate_scenario({"faults": {"stuck_channels": [5]}}, 1, plant=False)


def test_a_custom_plant_owns_the_other_tables():
    validate_scenario({"spring": {"extra_n": [0.1]}}, 3, plant=False)
    with pytest.raises(BadValueError, match="stuck_channels"):
        validate_scenario({"faults": {"stuck_channels": [9]}}, 3, plant=False)


def test_url_plant_selects_the_keys():
    scenario = {"plant": {"poisson_ratio": 0.3}}
    validate_scenario(scenario, 3, plant_model="cosserat")


def test_fault_plan_in_code_is_checked_against_the_board():
    from continuum_wrench.sim_backend.devices.backends import build_model

    class Flat:
        def __init__(self, n_segments: int = 3, scenario: object = None) -> None:
            self.n = 3 * n_segments

        def forces_n(self, t_ns, q):
            return [0.0] * self.n

    with pytest.raises(BadValueError, match="no such load-cell channel"):
        build_model(3, plant_factory=Flat, faults=FaultPlan(stuck_channels=(9,)))


def test_open_backend_refuses_before_anything_starts(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[faults]\nstuck_channels = [99]\n")
    with pytest.raises(BadValueError, match=r"s\.toml: \[faults\] stuck_channels\[0\] = 99"):
        open_backend(f"sim://?scenario={p}")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[faults]\nstuck_channels = [99]\n", "stuck_channels[0] = 99"),
        ('[faults]\nstuck_channels = "3"\n', "stuck_channels = '3'"),
        ("[faults]\nactuator_fault_index = 99\nactuator_fault_at_s = 1.0\n", "no such actuator"),
        ("[faults]\nactuator_fault_index = 99\n", "actuator_fault_index"),
        ("[bogus]\nx = 1\n", "[bogus]"),
    ],
)
@pytest.mark.parametrize("command", ["run", "probe"])
def test_cli_refuses_the_scenario(tmp_path, capsys, text, needle, command):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    if command == "run":
        argv = ["run", "--scenario", str(p), "--duration", "1", "--cpu", "none"]
    else:
        argv = ["probe", "--backend", f"sim://?scenario={p}", "--seconds", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "bad.toml" in err[0], err
