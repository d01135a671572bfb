"""Fixtures for the simulated-device tests (helpers live in sim_devices_kit.py)."""

from __future__ import annotations

import pytest
from sim_devices_kit import backend_params


@pytest.fixture(params=backend_params())
def url(request: pytest.FixtureRequest) -> str:
    return request.param
