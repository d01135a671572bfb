"""Simulated palpation tissue: dome geometry, normal spring contact, nodule, scenario table."""

from __future__ import annotations

import numpy as np
import pytest

from continuum_wrench.errors import BadValueError, UnknownKeyError
from continuum_wrench.sim_backend.plant import Load
from continuum_wrench.sim_backend.tissue import Tissue, TissueLoad
from continuum_wrench.sim_backend.truth_plant import plant_from_scenario

TABLE = {
    "kind": "tissue",
    "center_m": [0.03, 0.0, 0.09],
    "axis": [0.0, 0.0, -1.0],
    "stiffness_n_m": 100.0,
    "nodule_center_m": [0.01, 0.008],
    "nodule_radius_m": 0.004,
    "nodule_stiffness_n_m": 300.0,
}


def test_apex_contact_is_a_normal_spring():
    t = Tissue.from_table({k: v for k, v in TABLE.items() if k != "kind"}, "t")
    apex, normal = t.surface_point([0.0, 0.0])
    assert np.allclose(apex, [0.03, 0.0, 0.09 - 0.016])
    assert np.allclose(normal, [0.0, 0.0, -1.0])
    depth = 0.5e-3
    f = t.contact_force(apex - depth * normal)
    k = float(t.stiffness_at([0.0, 0.0]))
    assert np.allclose(f, k * depth * normal, rtol=1e-6)
    assert np.allclose(t.contact_force(apex + 1e-3 * normal), 0.0)


def test_contact_along_the_local_normal_off_apex():
    t = Tissue.from_table({k: v for k, v in TABLE.items() if k != "kind"}, "t")
    p, n = t.surface_point([0.012, -0.01])
    f = t.contact_force(p - 0.3e-3 * n)
    assert np.linalg.norm(f) == pytest.approx(
        float(t.stiffness_at([0.012, -0.01])) * 0.3e-3, rel=2e-2
    )
    assert np.dot(f / np.linalg.norm(f), n) == pytest.approx(1.0, abs=1e-3)


def test_nodule_is_stiffer():
    t = Tissue.from_table({k: v for k, v in TABLE.items() if k != "kind"}, "t")
    assert float(t.stiffness_at([0.01, 0.008])) == pytest.approx(400.0)
    assert float(t.stiffness_at([-0.015, -0.01])) == pytest.approx(100.0, abs=1e-3)


def test_scenario_dispatch_and_wrench():
    load = Load.from_table(TABLE, "scenario [[load]] #1", (0.0, 0.0, -9.81))
    assert isinstance(load, TissueLoad)
    plant = plant_from_scenario(3, {"load": [TABLE]})
    assert isinstance(plant.loads[0], TissueLoad)
    rot = np.eye(3)
    apex, _ = load.tissue.surface_point([0.0, 0.0])
    pos = apex + 0.5e-3 * np.array([0, 0, 1.0]) - 0.025 * rot[:, 2]
    w = load.wrench_on_end_disk(1.0, rot, pos)
    assert w[2] < 0 and np.allclose(w[3:], np.cross(0.025 * rot[:, 2], w[:3]))


def test_bad_tables_named():
    with pytest.raises(UnknownKeyError, match="stiffness_n_mm"):
        Load.from_table({**TABLE, "stiffness_n_mm": 1.0}, "w", (0, 0, -9.81))
    with pytest.raises(BadValueError, match="nodule_center_m"):
        Load.from_table({**TABLE, "nodule_center_m": [0.5, 0.0]}, "w", (0, 0, -9.81))


def test_penetration_and_clearance_are_the_contact_depth():
    t = Tissue.from_table({k: v for k, v in TABLE.items() if k != "kind"}, "t")
    p, n = t.surface_point([0.012, -0.01])
    for d in (0.1e-3, 0.5e-3, 2e-3):
        inside = p - d * n
        assert t.penetration_m(inside) == pytest.approx(d, rel=2e-2)
        assert float(t.clearance_m(inside)) == pytest.approx(-d, rel=2e-2)
        f = t.contact_force(inside)
        k = float(t.stiffness_at(t.to_local(inside)[:2]))
        assert np.linalg.norm(f) == pytest.approx(k * t.penetration_m(inside), rel=1e-9)
        outside = p + d * n
        assert t.penetration_m(outside) == 0.0
        assert float(t.clearance_m(outside)) == pytest.approx(d, rel=2e-2)
    below = t.to_base([0.0, 0.0, -0.003])  # under the base plane, inside the footprint
    assert float(t.clearance_m(below)) == pytest.approx(0.003)
    assert t.clearance_m(np.stack([p + 1e-3 * n, p - 1e-3 * n])).shape == (2,)
