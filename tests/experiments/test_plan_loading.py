"""One plan loader (``schema.load_document``) behind the bench and the scan plans."""

from __future__ import annotations

import tomllib

import pytest

from continuum_wrench.errors import BadValueError, ConfigError
from continuum_wrench.experiments.bench import DEFAULT_PLAN_TOML, load_plan, parse_plan
from continuum_wrench.experiments.palpation import (
    DEFAULT_SCAN_TOML,
    load_scan_plan,
    parse_scan_plan,
)

LOADERS = [
    (load_plan, parse_plan, DEFAULT_PLAN_TOML, "bench plan"),
    (load_scan_plan, parse_scan_plan, DEFAULT_SCAN_TOML, "scan plan"),
]


@pytest.mark.parametrize(("load", "parse", "default", "what"), LOADERS)
def test_a_file_and_the_default_give_the_same_plan_and_keep_the_text(
    tmp_path, load, parse, default, what
):
    path = tmp_path / "plan.toml"
    path.write_text(default, encoding="utf-8")
    from_file, from_default = load(path), load(None)
    assert repr(from_file) == repr(from_default)  # the scan plan holds arrays: no ==
    assert from_file.text == default
    assert repr(from_default) == repr(parse(tomllib.loads(default), f"default {what}", default))


@pytest.mark.parametrize(("load", "parse", "default", "what"), LOADERS)
def test_errors_name_the_file(tmp_path, load, parse, default, what):
    missing = tmp_path / "missing.toml"
    with pytest.raises(ConfigError, match=f"{what} file not found: .*missing.toml"):
        load(missing)
    broken = tmp_path / "broken.toml"
    broken.write_text("[unclosed\n", encoding="utf-8")
    with pytest.raises(BadValueError, match=f"{what} file .*broken.toml is not valid TOML"):
        load(broken)
    not_utf8 = tmp_path / "latin1.toml"
    not_utf8.write_bytes(b"x = '\xe9'\n")
    with pytest.raises(ConfigError, match=r"latin1\.toml is not valid TOML: not UTF-8"):
        load(not_utf8)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(default + "\nbogus_key = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=f"{what} .*unknown.toml"):
        load(unknown)
