"""Shared fixtures and hypothesis profile."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("dev", max_examples=25, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# The simulated rig runs on the virtual clock in the tests (sim://?clock=virtual: the board
# in lockstep with the host), so that results do not depend on how busy the machine is; the
# few tests of real-time behaviour say clock=real in their URL. Subprocesses inherit it.
os.environ.setdefault("CONTINUUM_WRENCH_SIM_CLOCK", "virtual")


@pytest.fixture(autouse=True)
def _sim_clock_of_the_test(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch):
    """A test marked ``realtime`` runs the simulator on real time (what it tests is real-time
    behaviour: watchdogs, stalls, receive stamps); its bounds must tolerate a loaded machine."""
    if request.node.get_closest_marker("realtime") is not None:
        monkeypatch.setenv("CONTINUUM_WRENCH_SIM_CLOCK", "real")
