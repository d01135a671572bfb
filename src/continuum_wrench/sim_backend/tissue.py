"""Simulated tissue for palpation (the paper's Experiment II): a prostate-sized dome.

The dome is half an ellipsoid with footprint 2a x 2b and height c (default 50 x 40 x 16 mm,
the paper's prostate model) standing on its base plane. Its pose in {b1} is given by the
centre of the base (``center_m``), the outward axis of the dome (``axis``: from the base
toward the apex) and the direction of its long footprint axis (``x_axis``,
orthogonalised against ``axis``). In the tissue frame {d} (x along the long axis, z along
the dome axis) the surface is F(x) = (x/a)^2 + (y/b)^2 + (z/c)^2 = 1, z >= 0.

Contact is a linear spring along the surface normal at the probe tip (the probe lies
along the end-disk axis, as the ``weight`` and ``spring`` loads of the plant): with the tip
inside the dome, the penetration depth is estimated to first order,
depth = (1 - sqrt(F)) / |grad sqrt(F)|, and the force on the probe is
k(p) depth n, n the outward unit normal there. The stiffness k(p) (N/m) is the surface
field ``stiffness_n_m`` + ``stiffness_gradient_n_m2`` . (x, y) plus a stiffer nodule under
one lobe: ``nodule_stiffness_n_m`` exp(-rho^2 / (2 r^2)), rho the footprint distance from
``nodule_center_m`` (x, y in {d}) and r = ``nodule_radius_m``.

Scenario table (``[[load]]`` of ``sim_backend.plant``)::

    [[load]]
    kind = "tissue"
    center_m = [0.03, 0.0, 0.09]
    axis = [-0.5, 0.0, -0.866]         # dome axis (base -> apex) in {b1}
    x_axis = [0.0, 1.0, 0.0]
    size_m = [0.050, 0.040, 0.016]     # footprint length, width, height
    stiffness_n_m = 150.0
    stiffness_gradient_n_m2 = [0.0, 0.0]
    nodule_center_m = [0.010, 0.008]
    nodule_radius_m = 0.005
    nodule_stiffness_n_m = 300.0
    probe_length_m = 0.025             # optional start_s, end_s, ramp_s
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.errors import BadValueError
from continuum_wrench.sim_backend.load_window import TIME_KEYS, TimedLoad, time_window

__all__ = ["TISSUE_KEYS", "Tissue", "TissueLoad"]

TISSUE_KEYS = (
    "center_m",
    "axis",
    "x_axis",
    "size_m",
    "stiffness_n_m",
    "stiffness_gradient_n_m2",
    "nodule_center_m",
    "nodule_radius_m",
    "nodule_stiffness_n_m",
    "probe_length_m",
)


def _unit(v: Any, where: str) -> np.ndarray:
    a = np.asarray(v, float)
    n = float(np.linalg.norm(a))
    if n == 0.0:
        raise BadValueError(f"{where} must be a non-zero vector")
    return a / n


@dataclass(frozen=True)
class Tissue:
    """The dome's geometry and stiffness field (SI; see the module doc)."""

    center_m: tuple[float, float, float] = (0.03, 0.0, 0.09)
    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    x_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    size_m: tuple[float, float, float] = (0.050, 0.040, 0.016)
    stiffness_n_m: float = 150.0
    stiffness_gradient_n_m2: tuple[float, float] = (0.0, 0.0)
    nodule_center_m: tuple[float, float] = (0.010, 0.008)
    nodule_radius_m: float = 0.005
    nodule_stiffness_n_m: float = 300.0

    @functools.cached_property
    def rotation(self) -> np.ndarray:
        """Columns: the tissue frame's x, y, z axes in {b1} (computed once: the plant asks
        for it at every contact update)."""
        z = _unit(self.axis, "tissue axis")
        x = np.asarray(self.x_axis, float)
        x = x - np.dot(x, z) * z
        if np.linalg.norm(x) < 1e-9:
            raise BadValueError("tissue x_axis must not be parallel to axis")
        x = x / np.linalg.norm(x)
        return np.stack([x, np.cross(z, x), z], axis=1)

    @property
    def semi_axes_m(self) -> np.ndarray:
        return np.array([self.size_m[0] / 2, self.size_m[1] / 2, self.size_m[2]])

    def to_local(self, p: Any) -> np.ndarray:
        """Points (..., 3) from {b1} to the tissue frame."""
        return (np.asarray(p, float) - np.asarray(self.center_m)) @ self.rotation

    def to_base(self, p_local: Any) -> np.ndarray:
        """Points (..., 3) from the tissue frame to {b1}."""
        return np.asarray(p_local, float) @ self.rotation.T + np.asarray(self.center_m)

    def surface_point(self, xy_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """Surface points and outward unit normals ({b1}, (..., 3)) above footprint points
        (x, y) (..., 2) of the tissue frame."""
        arr = np.asarray(xy_m, float)
        xy = np.atleast_2d(arr)
        a, b, c = self.semi_axes_m
        r2 = (xy[:, 0] / a) ** 2 + (xy[:, 1] / b) ** 2
        if np.any(r2 >= 1.0):
            raise BadValueError("palpation point outside the dome's footprint")
        z = c * np.sqrt(1.0 - r2)
        local = np.column_stack([xy, z])
        grad = local / np.array([a, b, c]) ** 2
        n_local = grad / np.linalg.norm(grad, axis=1, keepdims=True)
        pts, normals = self.to_base(local), n_local @ self.rotation.T
        if arr.ndim == 1:
            return pts[0], normals[0]
        return pts, normals

    def stiffness_at(self, xy_m: Any) -> np.ndarray:
        """k (N/m) of the field at footprint points (x, y) (..., 2)."""
        xy = np.asarray(xy_m, float)
        gx, gy = self.stiffness_gradient_n_m2
        base = self.stiffness_n_m + gx * xy[..., 0] + gy * xy[..., 1]
        rho2 = np.sum((xy - np.asarray(self.nodule_center_m)) ** 2, axis=-1)
        nod = self.nodule_stiffness_n_m * np.exp(-rho2 / (2.0 * self.nodule_radius_m**2))
        return np.maximum(base + nod, 0.0)

    def _penetration(self, tip_m: Any) -> tuple[float, np.ndarray, np.ndarray]:
        """(depth, outward unit normal in {d}, tip in {d}) of a tip; depth <= 0 outside."""
        local = self.to_local(tip_m)
        s = self.semi_axes_m
        u = local / s
        f = float(np.sqrt(np.dot(u, u)))
        if f == 0.0:
            return 0.0, np.array([0.0, 0.0, 1.0]), local
        grad = (u / s) / f  # gradient of sqrt(F)
        gnorm = float(np.linalg.norm(grad))
        return (1.0 - f) / gnorm, grad / gnorm, local

    def penetration_m(self, tip_m: Any) -> float:
        """How deep the tip at ``tip_m`` ({b1}) is inside the dome along the surface normal
        (first order, as :meth:`contact_force`); 0 outside the dome or below its base."""
        depth, _, local = self._penetration(tip_m)
        return max(depth, 0.0) if local[2] >= 0.0 else 0.0

    def clearance_m(self, points_m: Any) -> np.ndarray:
        """Distance (..., ) of points ({b1}, (..., 3)) from the dome, to first order
        (negative inside; the same first-order distance as :meth:`penetration_m`, and the
        base plane's distance below it)."""
        local = self.to_local(points_m)
        s = self.semi_axes_m
        u = local / s
        f = np.sqrt(np.sum(u * u, axis=-1))
        f = np.where(f == 0.0, 1e-12, f)
        grad = (u / s) / f[..., None]
        d = -(1.0 - f) / np.linalg.norm(grad, axis=-1)
        below = local[..., 2] < 0.0
        return np.where(below, np.maximum(d, -local[..., 2]), d)

    def contact_force(self, tip_m: np.ndarray) -> np.ndarray:
        """Force (3,) on the probe tip at ``tip_m`` ({b1}); zero outside the dome."""
        depth, n_local, local = self._penetration(tip_m)
        if local[2] < 0.0 or depth <= 0.0 or not np.any(local):
            return np.zeros(3)
        k = float(self.stiffness_at(local[:2]))
        return k * depth * (self.rotation @ n_local)

    @staticmethod
    def from_table(table: Mapping[str, Any], where: str) -> Tissue:
        """The tissue part of a ``[[load]] kind = "tissue"`` table (or a plan's [tissue])."""
        d = Tissue()
        center = schema.vector(table, "center_m", where, 3, d.center_m)
        axis = tuple(_unit(schema.vector(table, "axis", where, 3, d.axis), f"{where}.axis"))
        x_axis = schema.vector(table, "x_axis", where, 3, d.x_axis)
        size = schema.vector(table, "size_m", where, 3, d.size_m)
        if any(not 1e-3 <= v <= 0.5 for v in size):
            raise BadValueError(f"{where}.size_m must be lengths in [0.001, 0.5] m, got {size}")
        k = schema.number(table, "stiffness_n_m", where, default=d.stiffness_n_m, lo=0.0, hi=1e6)
        grad = schema.vector(table, "stiffness_gradient_n_m2", where, 2, (0.0, 0.0))
        nod = schema.vector(table, "nodule_center_m", where, 2, d.nodule_center_m)
        nr = schema.number(
            table, "nodule_radius_m", where, default=d.nodule_radius_m, lo=1e-4, hi=0.1
        )
        nk = schema.number(
            table, "nodule_stiffness_n_m", where, default=d.nodule_stiffness_n_m, lo=0.0, hi=1e6
        )
        tissue = Tissue(center, axis, x_axis, size, k, grad, nod, nr, nk)  # type: ignore[arg-type]
        tissue.rotation  # noqa: B018 - validates x_axis against axis
        a, b, _ = tissue.semi_axes_m
        if (nod[0] / a) ** 2 + (nod[1] / b) ** 2 >= 1.0:
            raise BadValueError(f"{where}.nodule_center_m {nod} is outside the dome's footprint")
        return tissue


@dataclass(frozen=True)
class TissueLoad(TimedLoad):
    """A ``[[load]] kind = "tissue"`` of the plant's scenario (same interface as ``Load``)."""

    tissue: Tissue
    kind: str = "tissue"
    start_s: float = 0.0
    end_s: float = math.inf
    ramp_s: float = 0.0
    probe_length_m: float = 0.025

    @staticmethod
    def from_table(table: Mapping[str, Any], where: str) -> TissueLoad:
        schema.check_keys(table, where, ("kind",), TIME_KEYS + TISSUE_KEYS)
        start, end, ramp = time_window(table, where)
        probe = schema.number(table, "probe_length_m", where, default=0.025, lo=0.0, hi=1.0)
        body = {k: v for k, v in table.items() if k not in ("kind", "probe_length_m", *TIME_KEYS)}
        return TissueLoad(Tissue.from_table(body, where), "tissue", start, end, ramp, probe)

    def wrench_on_end_disk(self, t_s: float, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """The contact wrench (6,) on the robot about the end-disk centre, {b1}."""
        s = self.scale(t_s)
        if s == 0.0:
            return np.zeros(6)
        arm = self.probe_length_m * rot[:, 2]
        force = s * self.tissue.contact_force(pos + arm)
        return np.concatenate([force, np.cross(arm, force)])
