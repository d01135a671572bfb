"""One minimum-jerk profile: the four places that time a path with it give the same numbers.

The reference formulas below are the ones each caller wrote inline before the profile
had one home: moves (``Trajectory``) and the palpation stream wrote
``tau**3 * (10 - 15 tau + 6 tau tau)`` and stay bit for bit; ``quintic`` and the scripted
teleop line wrote ``6 tau**2`` and differ from it by round-off only.
"""

from __future__ import annotations

import numpy as np
import pytest

from continuum_wrench.daq.control import ControlInput
from continuum_wrench.daq.motion import minimum_jerk, minimum_jerk_at, plan_move, quintic
from continuum_wrench.estimation import RobotModel
from continuum_wrench.experiments.palpation import _Stream
from continuum_wrench.teleop.script import Phase

TAUS = np.concatenate([np.linspace(0.0, 1.0, 1001), np.random.default_rng(7).random(1000)])


def _old_product(tau: float) -> float:
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _old_square(tau: float) -> float:
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def test_the_profile_is_the_minimum_jerk_polynomial():
    for tau in TAUS:
        assert minimum_jerk(float(tau)) == _old_product(float(tau))
        assert minimum_jerk(float(tau)) == pytest.approx(_old_square(float(tau)), abs=1e-15)
    assert minimum_jerk(0.0) == 0.0 and minimum_jerk(1.0) == 1.0
    assert minimum_jerk_at(-1.0, 2.0) == 0.0 and minimum_jerk_at(3.0, 2.0) == 1.0
    assert minimum_jerk_at(0.5, 0.0) == 1.0


def test_quintic_array_agrees_with_the_scalar_profile():
    s, _, _ = quintic(TAUS)
    assert np.array_equal(s, [minimum_jerk(float(t)) for t in TAUS])
    np.testing.assert_allclose(s, [_old_square(float(t)) for t in TAUS], rtol=0, atol=1e-15)


def test_move_setpoints_are_unchanged_bit_for_bit():
    model = RobotModel.reference()
    start = np.array([np.pi / 2, 0.0] * 3)
    goal = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    traj = plan_move(model, start, goal, 0.02, 2.0)
    assert traj._line is not None
    q0, dq = traj._line
    for t in np.linspace(-0.1, traj.duration_s + 0.1, 257):
        tau = min(max(t / traj.duration_s, 0.0), 1.0)
        assert np.array_equal(traj.setpoints_at(float(t)), q0 + _old_product(tau) * dq)


def test_scripted_line_is_unchanged_to_round_off():
    phase = Phase(kind="line", duration_s=1.5, offset_m=(0.01, -0.02, 0.005))
    start = np.array([0.1, 0.2, 0.3])
    for t in np.linspace(-0.1, 1.6, 171):
        tau = min(max(t / 1.5, 0.0), 1.0)
        want = start + _old_square(tau) * np.asarray(phase.offset_m)
        np.testing.assert_allclose(phase.position(start, float(t)), want, rtol=0, atol=1e-16)
    np.testing.assert_array_equal(phase.position(start, 2.0), start + np.asarray(phase.offset_m))


def test_palpation_stream_is_unchanged_bit_for_bit():
    path = np.array([[0.0, 0.0], [0.001, 0.002], [0.003, 0.002]])
    start = np.array([0.0001, -0.0002])
    stream = _Stream(path, 0.2, start)
    s_path = stream.s
    offset = start - path[0]
    zeros = np.zeros(2)
    for k in range(0, 260, 3):
        now_ns = k * 1_000_000
        inp = ControlInput(now_ns, now_ns, k, zeros, zeros, None, False, True)  # type: ignore[arg-type]
        out = stream.step(inp)
        tau = min(1.0, stream.t_ns / stream.duration_ns)
        u = _old_product(tau)
        want = np.array([np.interp(u, s_path, path[:, j]) for j in range(2)]) + (1.0 - u) * offset
        assert np.array_equal(out.setpoints_m, want)
    assert stream.done
