"""The pre-shared key file: mode 0600 exactly (docs/teleop.md), nothing else, 0400 included."""

from __future__ import annotations

import os

import pytest

from continuum_wrench.cli import main
from continuum_wrench.errors import KeyFileError
from continuum_wrench.teleop.protocol import load_key, write_key

REFUSED = [0o400, 0o200, 0o000, 0o700, 0o640, 0o604, 0o644, 0o660, 0o666, 0o601, 0o4600, 0o1600]


@pytest.mark.parametrize("mode", REFUSED, ids=[f"{m:04o}" for m in REFUSED])
def test_a_key_file_of_any_mode_but_0600_is_refused_naming_file_and_mode(tmp_path, mode):
    p = tmp_path / "teleop.key"
    write_key(p)
    os.chmod(p, mode)
    with pytest.raises(KeyFileError) as info:
        load_key(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(p) in msg and f"mode {mode:04o}" in msg and "chmod 600" in msg
    os.chmod(p, 0o600)
    assert len(load_key(p)) == 32


@pytest.mark.parametrize("command", ["teleop", "master"])
def test_the_cli_refuses_a_0400_key_file_with_one_line_and_status_2(tmp_path, capsys, command):
    key = tmp_path / "ro.key"
    write_key(key)
    os.chmod(key, 0o400)
    args = (
        ["teleop", "--backend", "sim://", "--key", str(key)]
        if command == "teleop"
        else ["master", "--connect", "127.0.0.1:1", "--key", str(key), "--keyboard"]
    )
    rc = main(args)
    out = capsys.readouterr()
    assert rc == 2 and out.out == ""
    lines = out.err.splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith(f"continuum-wrench {command}: error: key file {key} has mode 0400")
    assert lines[0].endswith(f"chmod 600 {key}")
