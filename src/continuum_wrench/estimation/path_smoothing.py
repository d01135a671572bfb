"""Continuous-curvature path smoothing of a waypoint polyline (pure).

K. Yang and S. Sukkarieh, "An Analytical Continuous-Curvature Path-Smoothing Algorithm",
IEEE T-RO 26(3), 2010, as written out in MODEL.md: each corner W1-W2-W3 is replaced by two
cubic Bezier curves B (from the tangent point on the incoming leg) and E (from the tangent
point on the outgoing leg), with curvature 0 at the tangent points, rising monotonically
to exactly ``kappa_max`` where they join. The smoothed path is line, B, E reversed, line,
... It is G2: position, tangent and curvature are continuous, and the largest curvature
is ``kappa_max`` (reached at each corner's joint).

Constants (MODEL.md): c2 = 2 (sqrt 6 - 1) / 5, c1 = c2^2 + 5 c2 + 4 (7.2351; the paper's
7.2364 is c2 rounded to 0.58), c3 = (c2 + 4) / (c1 + 6), c4 = (c2 + 4)^2 / (54 c3).
For a heading change gamma (beta = gamma / 2)::

    d = c4 sin(beta) / (kappa_max cos^2(beta)),  h = c3 d,  g = c2 c3 d,
    k = 6 c3 cos(beta) d / (c2 + 4)

A (near) reversal of direction is left as a sharp vertex and reported with an infinite
curvature. A corner whose d does not fit in the legs cannot meet the bound there. It is
reported, not raised: :class:`CornerReport` says so, and that corner is smoothed with the largest d
that fits, so its curvature (``kappa_achieved``) is above the bound. Each corner may use
half of an interior leg and all of the first and the last leg. Works in 2-D and 3-D (each
corner lies in the plane of its two legs). Lengths in any consistent unit (SI: metres and
1/m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from continuum_wrench.errors import InputError, NonFiniteError, ShapeError

Array = NDArray[np.float64]

__all__ = [
    "C1",
    "C2",
    "C3",
    "C4",
    "CornerReport",
    "SmoothPath",
    "bezier_curvature",
    "corner_beziers",
    "smooth_path",
]

C2 = 2.0 * (math.sqrt(6.0) - 1.0) / 5.0
C1 = C2 * C2 + 5.0 * C2 + 4.0
C3 = (C2 + 4.0) / (C1 + 6.0)
C4 = (C2 + 4.0) ** 2 / (54.0 * C3)

_COLLINEAR = 1e-9  # rad: heading changes below this need no smoothing
_REVERSAL = math.pi - 1e-3  # rad: heading changes above this are left as a sharp vertex


def _unit(v: Array) -> Array:
    return v / np.linalg.norm(v)


def corner_beziers(
    w1: Array, w2: Array, w3: Array, kappa_max: float, d: float | None = None
) -> tuple[Array, Array, float, float]:
    """Control points B (4, dim) and E (4, dim) of the corner at w2, its d and gamma.

    ``d`` overrides the tangent-point distance (used when the legs are too short); by
    default it is the value that makes the joint curvature exactly ``kappa_max``.
    B runs from B0 (on the leg to w1, curvature 0) to B3 (the joint); E likewise from E0 on
    the leg to w3.
    """
    u1 = _unit(np.asarray(w1, float) - w2)
    u2 = _unit(np.asarray(w3, float) - w2)
    cos_between = float(np.clip(np.dot(u1, u2), -1.0, 1.0))
    gamma = math.pi - math.acos(cos_between)  # heading change
    beta = gamma / 2.0
    if d is None:
        d = C4 * math.sin(beta) / (kappa_max * math.cos(beta) ** 2)
    h, g = C3 * d, C2 * C3 * d
    k = 6.0 * C3 * math.cos(beta) * d / (C2 + 4.0)
    b0 = w2 + d * u1
    b1 = b0 - g * u1
    b2 = b1 - h * u1
    e0 = w2 + d * u2
    e1 = e0 - g * u2
    e2 = e1 - h * u2
    ud = _unit(e2 - b2)
    b3 = b2 + k * ud
    e3 = e2 - k * ud
    return np.stack([b0, b1, b2, b3]), np.stack([e0, e1, e2, e3]), float(d), gamma


def _bezier(ctrl: Array, t: Array) -> tuple[Array, Array, Array]:
    """Point, first and second derivative of a cubic Bezier at parameters t (m,)."""
    t = t[:, None]
    p0, p1, p2, p3 = ctrl
    s = 1.0 - t
    pt = s**3 * p0 + 3 * s**2 * t * p1 + 3 * s * t**2 * p2 + t**3 * p3
    d1 = 3 * s**2 * (p1 - p0) + 6 * s * t * (p2 - p1) + 3 * t**2 * (p3 - p2)
    d2 = 6 * s * (p2 - 2 * p1 + p0) + 6 * t * (p3 - 2 * p2 + p1)
    return pt, d1, d2


def bezier_curvature(ctrl: Array, t: Array) -> Array:
    """Curvature |B' x B''| / |B'|^3 of a cubic Bezier (2-D or 3-D) at parameters t."""
    _, d1, d2 = _bezier(np.asarray(ctrl, float), np.asarray(t, float))
    if d1.shape[1] == 2:
        cross = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    else:
        cross = np.linalg.norm(np.cross(d1, d2), axis=1)
    return cross / np.linalg.norm(d1, axis=1) ** 3


@dataclass(frozen=True)
class CornerReport:
    """One interior waypoint: whether the curvature bound is met there."""

    index: int  # waypoint index of the corner W2
    heading_change_rad: float  # gamma
    d_required: float  # tangent-point distance that meets kappa_max exactly
    d_available: float  # what the two legs allow
    kappa_achieved: float  # the joint curvature of the curves used (= kappa_max if feasible)
    feasible: bool


@dataclass(frozen=True)
class _Piece:
    kind: str  # "line" or "bezier"
    ctrl: Array  # (2, dim) line end points or (4, dim) Bezier control points
    length: float


@dataclass(frozen=True)
class SmoothPath:
    """The smoothed path: pieces in order, and a report per corner."""

    kappa_max: float
    pieces: tuple[_Piece, ...]
    corners: tuple[CornerReport, ...]
    start: Array
    end: Array

    @property
    def feasible(self) -> bool:
        """True when every corner meets the curvature bound."""
        return all(c.feasible for c in self.corners)

    @property
    def infeasible_corners(self) -> tuple[CornerReport, ...]:
        return tuple(c for c in self.corners if not c.feasible)

    @property
    def length(self) -> float:
        return float(sum(p.length for p in self.pieces))

    def sample(self, step: float) -> tuple[Array, Array, Array]:
        """Points (m, dim), cumulative arc length (m,) and curvature (m,) about every
        ``step`` of arc length (each piece gets at least 8 intervals on a curve)."""
        if not (math.isfinite(step) and step > 0):
            raise InputError(f"step must be a positive length, got {step!r}")
        pts: list[Array] = [self.start[None, :]]
        kap: list[Array] = [np.zeros(1)]
        for p in self.pieces:
            n = max(1 if p.kind == "line" else 8, math.ceil(p.length / step))
            t = np.linspace(0.0, 1.0, n + 1)[1:]
            if p.kind == "line":
                pts.append(p.ctrl[0] + t[:, None] * (p.ctrl[1] - p.ctrl[0]))
                kap.append(np.zeros(t.size))
            else:
                pt, _, _ = _bezier(p.ctrl, t)
                pts.append(pt)
                kap.append(bezier_curvature(p.ctrl, t))
        points = np.concatenate(pts)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return points, s, np.concatenate(kap)


def _bezier_length(ctrl: Array) -> float:
    t = np.linspace(0.0, 1.0, 65)
    pt, _, _ = _bezier(ctrl, t)
    return float(np.sum(np.linalg.norm(np.diff(pt, axis=0), axis=1)))


def smooth_path(waypoints: Array, kappa_max: float) -> SmoothPath:
    """Smooth a polyline (m >= 2 waypoints, 2-D or 3-D) with curvature bound ``kappa_max``.

    Repeated consecutive waypoints are an error; collinear corners are left as they are.
    """
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2 or w.shape[0] < 2 or w.shape[1] not in (2, 3):
        raise ShapeError(f"waypoints must be (m >= 2, 2 or 3), got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise NonFiniteError("waypoints must be finite")
    if not (isinstance(kappa_max, int | float) and math.isfinite(kappa_max) and kappa_max > 0):
        raise InputError(f"kappa_max must be a positive curvature, got {kappa_max!r}")
    legs = np.linalg.norm(np.diff(w, axis=0), axis=1)
    if np.any(legs <= 0.0):
        i = int(np.argmin(legs))
        raise InputError(f"waypoints {i} and {i + 1} coincide: every leg needs a length")
    m = w.shape[0]
    corners: list[CornerReport] = []
    curves: list[tuple[int, Array, Array, float]] = []  # (index, B, E, d)
    for i in range(1, m - 1):
        u1 = _unit(w[i - 1] - w[i])
        u2 = _unit(w[i + 1] - w[i])
        gamma = math.pi - math.acos(float(np.clip(np.dot(u1, u2), -1.0, 1.0)))
        if gamma < _COLLINEAR:
            continue
        beta = gamma / 2.0
        if gamma > _REVERSAL:  # no finite curve turns back on (nearly) the same line
            corners.append(CornerReport(i, gamma, math.inf, 0.0, math.inf, False))
            continue
        need = C4 * math.sin(beta) / (kappa_max * math.cos(beta) ** 2)
        avail_in = legs[i - 1] if i == 1 else legs[i - 1] / 2.0
        avail_out = legs[i] if i == m - 2 else legs[i] / 2.0
        avail = float(min(avail_in, avail_out))
        d = min(need, avail)
        feasible = need <= avail * (1.0 + 1e-12)
        achieved = C4 * math.sin(beta) / (d * math.cos(beta) ** 2)
        b, e, d, _ = corner_beziers(w[i - 1], w[i], w[i + 1], kappa_max, d)
        corners.append(
            CornerReport(i, gamma, need, avail, kappa_max if feasible else achieved, feasible)
        )
        curves.append((i, b, e, d))
    by_index = {i: (b, e) for i, b, e, _ in curves}
    pieces: list[_Piece] = []
    cursor = w[0]
    for i in range(1, m):
        if i in by_index:
            b, e = by_index[i]
            pieces.append(_Piece("line", np.stack([cursor, b[0]]), _dist(cursor, b[0])))
            pieces.append(_Piece("bezier", b, _bezier_length(b)))
            rev = e[::-1].copy()
            pieces.append(_Piece("bezier", rev, _bezier_length(rev)))
            cursor = e[0]
        else:  # the last waypoint, or a collinear / reversal corner: a plain vertex
            pieces.append(_Piece("line", np.stack([cursor, w[i]]), _dist(cursor, w[i])))
            cursor = w[i]
    pieces = [p for p in pieces if p.length > 0.0]
    return SmoothPath(float(kappa_max), tuple(pieces), tuple(corners), w[0].copy(), w[-1].copy())


def _dist(a: Array, b: Array) -> float:
    return float(np.linalg.norm(np.asarray(b) - np.asarray(a)))
