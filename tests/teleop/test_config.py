"""Teleop configuration and master scripts as data: schema, units in names, the docs."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from continuum_wrench.errors import BadValueError, UnknownKeyError
from continuum_wrench.teleop.config import TeleopConfig, parse_address
from continuum_wrench.teleop.script import MasterScript

DOC = Path(__file__).resolve().parents[2] / "docs" / "teleop.md"


def _toml_blocks() -> list[str]:
    return re.findall(r"```toml\n(.*?)```", DOC.read_text(), flags=re.S)


def test_the_documented_defaults_are_the_defaults():
    (block,) = _toml_blocks()
    assert TeleopConfig.from_mapping(tomllib.loads(block)) == TeleopConfig()


def test_the_documented_script_parses():
    text = DOC.read_text()
    start = text.index("    rate_hz = 200.0")  # the quick start's circle.toml (a heredoc)
    lines = []
    for line in text[start:].splitlines():
        if not line.startswith("    ") or line.strip() == "EOF":
            break
        lines.append(line[4:])
    script = MasterScript.from_mapping(tomllib.loads("\n".join(lines)))
    assert script.duration_s == pytest.approx(0.5 + 0.5 + 4.0 + 1.0)
    _mode, buttons, values = script.at(1.0 + 2.0)  # half way round the circle
    assert buttons == 1 and values[0] == pytest.approx(-0.012)


def test_unknown_keys_and_wrong_units_are_rejected_by_name():
    with pytest.raises(UnknownKeyError, match=r"command_timeout_ms.*command_timeout_s"):
        TeleopConfig.from_mapping({"safety": {"command_timeout_ms": 20}})
    with pytest.raises(UnknownKeyError, match="joystick"):
        TeleopConfig.from_mapping({"joystick": {}})
    with pytest.raises(BadValueError, match="force_soft_limit_n"):
        TeleopConfig.from_mapping({"safety": {"force_soft_limit_n": 9.9}})
    with pytest.raises(BadValueError, match="gain_per_s"):
        TeleopConfig.from_mapping({"motion": {"gain_per_s": -1.0}})
    with pytest.raises(BadValueError, match="HOST:PORT"):
        TeleopConfig.from_mapping({"link": {"listen": "localhost"}})
    with pytest.raises(BadValueError, match="radius_m"):
        MasterScript.from_mapping({"phase": [{"kind": "circle", "radius_m": "x", "period_s": 1}]})
    with pytest.raises(UnknownKeyError, match="speed_mm_s"):
        MasterScript.from_mapping({"phase": [{"kind": "twist", "speed_mm_s": 1, "duration_s": 1}]})


def test_addresses():
    assert parse_address("127.0.0.1:47010") == ("127.0.0.1", 47010)
    assert parse_address("[::1]:5") == ("::1", 5)
    with pytest.raises(BadValueError):
        parse_address("127.0.0.1:99999")


def test_keyboard_master_keys_and_terminal():
    import io

    from continuum_wrench.errors import InputError
    from continuum_wrench.teleop.master import keyboard_twist, play_keyboard

    assert keyboard_twist("dw", 0.005) == [0.005, 0.005, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert keyboard_twist("af", 0.002) == [-0.002, 0.0, -0.002, 0.0, 0.0, 0.0, 0.0]
    assert keyboard_twist("xyz", 0.002) == [0.0] * 7
    with pytest.raises(InputError, match="terminal"):
        play_keyboard(None, stdin=io.StringIO(""))  # type: ignore[arg-type]
