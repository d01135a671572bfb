"""Torsional stiffness of a multi-backbone segment from its disk design (docs/cosserat.md).

When a segment twists by phi' per unit length, the spacer disks carry every secondary
backbone around the segment axis at the pitch radius r. What that costs depends on how the
holes hold the backbones:

- **free** (``hole_fit = 0``, loose holes): a secondary spins about its own axis and tilts in
  its holes. Between two disks it is a straight chord, so it stores no energy (to second
  order in r phi'): only the segment's central backbone resists, G J_c = E I_c / (1 + nu).
- **tight** (``hole_fit = 1``): the hole locks the secondary's spin, so it twists with the
  disks (its own G J_b), and it holds the backbone's tangent along the disk normal. A span of
  length h between two disks then has clamped ends that are offset sideways by r phi' h: an
  S-bend of energy 6 E I_b (r phi' h)^2 / h^3 per span, i.e. 6 E I_b r^2 phi'^2 / h^2 per
  unit length, which is a torsional stiffness of 12 E I_b r^2 / h^2 per backbone (36 E I_b
  r^2 / h^2 for the three of a segment).
- **in between**: a hole of partial fit is an end restraint of rotational stiffness k_theta
  on each span. The antisymmetric (S) mode of a span with end springs k_theta has the
  lateral stiffness 12 E I_b / h^3 times f = k_theta h / (k_theta h + 6 E I_b), which is
  ``hole_fit``. The same grip is taken to lock the spin in proportion, so
  G J_eff = G J_c + f (sum G J_b + 12 sum E I_b r^2 / h^2), linear in f.

The sums run over every secondary that passes through the segment (its own three and the
distal segments', which run inside the proximal tubes of the Table II robot and bend with
them). G = E / (2 (1 + nu)) and J = 2 I, so G J = E I / (1 + nu).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from continuum_wrench.errors import InputError
from continuum_wrench.estimation import RobotModel

__all__ = ["SegmentTorsion", "check_hole_fit", "segment_torsion"]


@dataclass(frozen=True)
class SegmentTorsion:
    """The parts of one segment's torsional stiffness (N m^2) and their sum.

    Attributes:
        central: G J of the segment's central backbone.
        secondaries: sum of G J over the secondaries passing through the segment.
        s_bend: 12 sum(E I_b) r^2 / h^2, the tight holes' S-bending spans.
        composite: central + secondaries (the continuous-disk composite G J).
        effective: central + hole_fit (secondaries + s_bend).
    """

    central: float
    secondaries: float
    s_bend: float
    composite: float
    effective: float


def check_hole_fit(hole_fit: float, name: str = "hole_fit") -> float:
    """``hole_fit`` as a float in [0, 1]; otherwise :class:`InputError` naming it."""
    try:
        f = float(hole_fit)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number in [0, 1], got {hole_fit!r}") from None
    if not (math.isfinite(f) and 0.0 <= f <= 1.0):
        raise InputError(f"{name} must be in [0, 1], got {hole_fit!r}")
    return f


def segment_torsion(
    robot: RobotModel, hole_fit: float, disk_pitch_m: float, poisson_ratio: float = 0.33
) -> tuple[SegmentTorsion, ...]:
    """Every segment's torsional stiffness from the disk design (module doc).

    ``hole_fit`` in [0, 1] (0 loose, 1 tight), ``disk_pitch_m`` the disk pitch h.
    """
    f = check_hole_fit(hole_fit)
    if not (math.isfinite(disk_pitch_m) and disk_pitch_m > 0.0):
        raise InputError(f"disk_pitch_m must be positive, got {disk_pitch_m!r}")
    ei = [s.bending_stiffness_nm2 for s in robot.segments]
    r = robot.pitch_radius_m
    out = []
    for k in range(len(ei)):
        sec_ei = 3.0 * sum(ei[k:])
        central = ei[k] / (1.0 + poisson_ratio)
        secondaries = sec_ei / (1.0 + poisson_ratio)
        s_bend = 12.0 * sec_ei * r * r / (disk_pitch_m * disk_pitch_m)
        out.append(
            SegmentTorsion(
                central=central,
                secondaries=secondaries,
                s_bend=s_bend,
                composite=central + secondaries,
                effective=central + f * (secondaries + s_bend),
            )
        )
    return tuple(out)
