"""Yang & Sukkarieh continuous-curvature smoothing (MODEL.md): bound, continuity, reports."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.errors import InputError, ShapeError
from continuum_wrench.estimation.path_smoothing import (
    C1,
    C2,
    bezier_curvature,
    corner_beziers,
    smooth_path,
)


def _deriv(ctrl, t):
    p0, p1, p2, p3 = ctrl
    s = 1 - t
    return 3 * s**2 * (p1 - p0) + 6 * s * t * (p2 - p1) + 3 * t**2 * (p3 - p2)


def test_constants():
    assert C2 == pytest.approx(0.57980, abs=1e-5)
    assert C1 == pytest.approx(7.2351, abs=1e-4)


def _corner(angle_deg, legs=(10.0, 10.0)):
    a = math.radians(angle_deg)
    w1 = np.array([-legs[0], 0.0])
    w2 = np.zeros(2)
    w3 = legs[1] * np.array([math.cos(a), math.sin(a)])
    return w1, w2, w3


@given(st.floats(2.0, 170.0), st.floats(0.05, 5.0))
def test_joint_curvature_is_the_bound_and_monotone(turn_deg, kappa):
    w1, w2, w3 = _corner(turn_deg)
    b, e, d, gamma = corner_beziers(w1, w2, w3, kappa)
    assert gamma == pytest.approx(math.radians(turn_deg), abs=1e-9)
    t = np.linspace(0.0, 1.0, 401)
    kb, ke = bezier_curvature(b, t), bezier_curvature(e, t)
    assert kb[0] == pytest.approx(0.0, abs=1e-9 * kappa)
    assert ke[0] == pytest.approx(0.0, abs=1e-9 * kappa)
    assert kb[-1] == pytest.approx(kappa, rel=1e-9)
    assert ke[-1] == pytest.approx(kappa, rel=1e-9)
    assert np.max(kb) == pytest.approx(kappa, rel=1e-9)
    assert np.all(np.diff(kb) >= -1e-9 * kappa)  # rises monotonically to the joint
    # G1 at the joint: B3 = E3 and the tangents are parallel (E is traversed reversed)
    assert np.allclose(b[3], e[3], atol=1e-9 * d)
    tb, te = _deriv(b, 1.0), -_deriv(e, 1.0)
    assert np.dot(tb, te) / (np.linalg.norm(tb) * np.linalg.norm(te)) == pytest.approx(1.0)
    # the tangent points lie on the legs at distance d
    assert np.linalg.norm(b[0] - w2) == pytest.approx(d)


@given(
    st.lists(
        st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-50, 50)),
        min_size=3,
        max_size=7,
    ),
    st.floats(0.1, 2.0),
)
def test_whole_path_continuous_and_bounded(points, kappa):
    w = np.array(points)
    legs = np.linalg.norm(np.diff(w, axis=0), axis=1)
    if np.any(legs < 1.0):
        return
    path = smooth_path(w, kappa)
    pts, s, k = path.sample(0.02)
    assert np.allclose(pts[0], w[0]) and np.allclose(pts[-1], w[-1])
    # position continuous: no jump larger than the sampling step allows
    assert np.max(np.diff(s)) < 0.05 + 1e-9
    if path.feasible:
        assert np.max(k) <= kappa * (1 + 1e-9)
        if path.corners:
            assert np.max(k) == pytest.approx(kappa, rel=1e-6)
    else:
        worst = max(c.kappa_achieved for c in path.infeasible_corners)
        assert worst > kappa
        finite = [c.kappa_achieved for c in path.corners if math.isfinite(c.kappa_achieved)]
        if finite:  # reversals are sharp vertices (infinite curvature, not sampled)
            assert np.max(k) == pytest.approx(max(finite), rel=1e-6)
    # curvature continuous along the path: consecutive pieces agree at their junctions
    for a, b in zip(path.pieces[:-1], path.pieces[1:], strict=True):
        ka = 0.0 if a.kind == "line" else bezier_curvature(a.ctrl, np.array([1.0]))[0]
        kb = 0.0 if b.kind == "line" else bezier_curvature(b.ctrl, np.array([0.0]))[0]
        assert ka == pytest.approx(kb, abs=1e-7 * max(kappa, ka, kb))
        assert np.allclose(a.ctrl[-1], b.ctrl[0], atol=1e-9)


def test_short_legs_reported_not_raised():
    w = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    path = smooth_path(w, 0.5)  # a 90 deg turn at kappa 0.5 needs d = 3.17 > 0.5
    assert not path.feasible
    bad = path.infeasible_corners
    assert [c.index for c in bad] == [1, 2]
    assert bad[0].d_required == pytest.approx(3.1748702971739786)
    assert bad[0].d_available == pytest.approx(0.5)
    assert bad[0].kappa_achieved == pytest.approx(0.5 * 3.1748702971739786 / 0.5)
    _, _, k = path.sample(0.01)
    assert np.max(k) == pytest.approx(bad[0].kappa_achieved, rel=1e-6)


def test_feasible_when_legs_long_enough():
    w = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [20.0, 12.0]])
    path = smooth_path(w, 0.5)
    assert path.feasible and len(path.corners) == 2
    assert all(c.kappa_achieved == 0.5 for c in path.corners)


def test_collinear_and_reversal():
    straight = smooth_path(np.array([[0.0, 0], [1, 0], [2, 0]]), 1.0)
    assert straight.corners == () and straight.length == pytest.approx(2.0)
    back = smooth_path(np.array([[0.0, 0], [1, 0], [0, 0]]), 1.0)
    assert not back.feasible and math.isinf(back.corners[0].d_required)


def test_bad_input():
    with pytest.raises(ShapeError):
        smooth_path(np.zeros((1, 2)), 1.0)
    with pytest.raises(InputError, match="coincide"):
        smooth_path(np.array([[0.0, 0], [0, 0], [1, 1]]), 1.0)
    with pytest.raises(InputError, match="kappa_max"):
        smooth_path(np.array([[0.0, 0], [1, 0]]), 0.0)
