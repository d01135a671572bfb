"""The energy of eq. (14) (plus gravity) and its analytic gradient."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from continuum_wrench.estimation import RobotModel

from .helpers import random_psi, robot


def fd_gradient(model: RobotModel, psi: np.ndarray, h: float = 1e-6) -> np.ndarray:
    out = np.zeros_like(psi)
    for j in range(psi.size):
        dp = np.zeros_like(psi)
        dp[j] = h
        out[j] = (model.energy(psi + dp) - model.energy(psi - dp)) / (2 * h)
    return out


def test_energy_single_segment_formula():
    model = robot(1)
    th, d = np.radians(40.0), np.radians(10.0)
    eps = th - np.pi / 2
    seg = model.segments[0]
    ei = seg.bending_stiffness_nm2
    di = d + np.arange(3) * 2 * np.pi / 3
    li = seg.length_m + 3e-3 * np.cos(di) * eps
    expected = 0.5 * eps**2 * (ei / seg.length_m + np.sum(ei / li))
    assert model.energy([th, d]) == pytest.approx(expected, rel=1e-14)


def test_energy_gradient_model_md_closed_form():
    model = robot(1)
    th, d = np.radians(40.0), np.radians(10.0)
    eps = th - np.pi / 2
    seg = model.segments[0]
    ei, L, r = seg.bending_stiffness_nm2, seg.length_m, 3e-3
    di = d + np.arange(3) * 2 * np.pi / 3
    li = L + r * np.cos(di) * eps
    d_th = eps * (ei / L + np.sum(ei / li)) - 0.5 * eps**2 * np.sum(ei / li**2 * r * np.cos(di))
    d_de = 0.5 * eps**3 * np.sum(ei / li**2 * r * np.sin(di))
    np.testing.assert_allclose(model.energy_gradient([th, d]), [d_th, d_de], rtol=1e-13)


@given(st.integers(1, 4), st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([0.0, 0.05]))
def test_gradient_equals_finite_differences(n, seed, corrected, mass):
    rng = np.random.default_rng(seed)
    model = robot(n, mass=mass, corrected=corrected, gravity_m_s2=[1.0, -3.0, -9.0])
    psi = random_psi(rng, n, 20, 89)
    grad = model.energy_gradient(psi)
    fd = fd_gradient(model, psi)
    scale = max(np.max(np.abs(fd)), 1e-12)
    assert np.max(np.abs(grad - fd)) / scale < 1e-7


def test_gravity_energy_matches_quadrature_of_the_arc():
    """E_g = -gamma g . integral of the backbone curve (centroid formula of MODEL.md)."""
    model = robot(3, mass=0.02, gravity_m_s2=[0.0, 2.0, -9.81])
    psi = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
    curve = model.backbone_curve(psi, points_per_segment=4000)
    g = np.array([0.0, 2.0, -9.81])
    total = 0.0
    for t, seg in enumerate(model.segments):
        pts = curve[t * 4000 : (t + 1) * 4000 + 1]
        mid = 0.5 * (pts[1:] + pts[:-1])
        ds = seg.length_m / 4000
        total += -seg.mass_per_length_kg_m * ds * np.sum(mid @ g)
    elastic = robot(3).energy(psi)
    assert model.energy(psi) - elastic == pytest.approx(total, rel=1e-6)
