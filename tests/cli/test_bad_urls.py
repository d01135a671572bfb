"""Malformed backend URLs are typed errors naming the URL (issue 14), exit 2 on the CLI."""

from __future__ import annotations

import pytest

from continuum_wrench.actuation.registry import open_backend, url_segments
from continuum_wrench.cli import main
from continuum_wrench.errors import BadValueError

MALFORMED = ["sim:/", "sim:", "sim://x", "sim:x", "sim+serial:/", "sim+serial://host", "sim:///p"]


@pytest.mark.parametrize("url", MALFORMED)
def test_malformed_sim_urls_are_errors(url):
    with pytest.raises(BadValueError, match="malformed") as info:
        open_backend(url)
    assert repr(url) in str(info.value)


@pytest.mark.parametrize("url", ["sim://", "sim://?segments=3", "sim+serial://?baud=115200"])
def test_well_formed_sim_urls_are_accepted(url):
    backend = open_backend(url)  # not opened: nothing starts
    assert backend.config.n_segments == 3


@pytest.mark.parametrize(
    "url", ["serial://dev/ttyACM0", "serial:/dev/ttyACM0", "can:/socketcan/can0"]
)
def test_malformed_device_urls_are_errors(url):
    with pytest.raises(BadValueError, match="malformed"):
        open_backend(url)


@pytest.mark.parametrize("query", ["segments=abc", "segments=-1", "segments=2.5", "segments=nan"])
def test_bad_segments_name_the_url(query):
    with pytest.raises(BadValueError, match="segments"):
        url_segments(f"sim://?{query}")


@pytest.mark.parametrize("url", ["sim:/", "sim:", "sim://x", "sim://?segments=abc"])
@pytest.mark.parametrize("command", ["probe", "run"])
def test_cli_exits_2_with_one_line(capsys, url, command):
    if command == "probe":
        argv = ["probe", "--backend", url, "--seconds", "1"]
    else:
        argv = ["run", "--backend", url, "--duration", "1", "--cpu", "none"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and url in err[0], err
