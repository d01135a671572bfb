"""5-DOF probe IK (damped least squares): reachable targets are met, others reported."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.errors import InputError, UnreachableError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.ik import probe_pose, solve_probe_ik

MODEL = RobotModel.reference()
PROBE = 0.025
SEED = np.radians([60.0, 0.0, 60.0, 0.0, 60.0, 0.0])


@settings(max_examples=15)
@given(
    st.lists(st.floats(10.0, 70.0), min_size=3, max_size=3),
    st.lists(st.floats(-179.0, 179.0), min_size=3, max_size=3),
)
def test_reachable_targets_are_met(bends, deltas):
    psi = np.empty(6)
    psi[0::2] = np.radians(90.0 - np.array(bends))
    psi[1::2] = np.radians(deltas)
    tip, axis = probe_pose(MODEL, psi, PROBE)
    res = solve_probe_ik(MODEL, tip, axis, PROBE, SEED)
    assert res.converged, res.reason
    got_tip, got_axis = probe_pose(MODEL, res.psi, PROBE)
    assert np.linalg.norm(got_tip - tip) <= 1e-6
    assert math.acos(min(1.0, float(np.dot(got_axis, axis)))) <= 1e-4
    MODEL.check_psi(res.psi)  # within the bend limits


def test_unreachable_reported_with_errors():
    res = solve_probe_ik(MODEL, [0.0, 0.0, 0.5], [0, 0, 1], PROBE, SEED, max_iterations=50)
    assert not res.converged
    assert res.position_error_m > 0.3
    assert "not reached" in res.reason
    with pytest.raises(UnreachableError, match="not reached"):
        res.require()


def test_bad_axis():
    with pytest.raises(InputError):
        solve_probe_ik(MODEL, [0.0, 0.0, 0.1], [0, 0, 0], PROBE, SEED)
