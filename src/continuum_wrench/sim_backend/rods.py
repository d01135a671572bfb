"""A second, independent truth: every backbone its own Cosserat rod, coupled at discrete disks.

The composite model of :mod:`.cosserat` lumps the spacer disks into a continuous rigid
cross-section. This model does not: each backbone (the primary of every segment and every
secondary) is a Kirchhoff rod with stiffness diag(E I, E I, G J), and the disks are rigid
bodies at pitch h along the primaries (the multi-rod formulation of Till & Rucker's parallel
and tendon robots and of Orekhov & Simaan; docs/cosserat.md, "The rods truth"):

- the primary of segment k is extensible (v = (0, 0, 1 + n_3 / E A)) and clamped to every
  disk of its segment; consecutive primaries meet at the end disks;
- secondary (t, i) passes through the hole at x_i = r [cos (i-1) beta, sin (i-1) beta, 0] of
  the base plate and of every disk of segments 1..t and is clamped to the end disk of t.
  Tight holes (``hole_fit = 1``, the default): at each disk the backbone is at the hole,
  along the disk normal and turns with the disk (position, tangent and spin), but slides
  without friction, so the hole's force on it is normal to the disk's axis, with the
  configurational (Eshelby) force of a rod sliding through a clamp. Loose holes
  (``hole_fit = 0``): only the position is held; the rod runs on continuously (frame and
  moment), guided along the base plate's normal and free to spin there. A secondary is
  inextensible between the holes; its axial compliance is the actuator-side spring of the
  composite (assumption 6): its path length is l0_t + q_ti - tau_ti l0_t / (E A)_t;
- gravity is the composite's gamma_k g per length of the primary (the disks' and the
  secondaries' mass with it); the tip wrench acts on the last disk about its centre.

Unknowns: every disk's pose, the internal wrench at the start of every span (a rod between
two consecutive disks) and every secondary span's arc length. Residuals: each span, shot
from its start disk, ends at its end disk's hole with its frame; each disk is in
equilibrium; the axial force is continuous through a hole; each secondary obeys its length
law. All spans are integrated at once (RK4, vectorised over spans and finite-difference
columns), the sparse Jacobian comes from a column colouring of its pattern, and Newton uses
a sparse LU with Deuflhard's natural monotonicity test. Cold starts follow a continuation
from the straight, unloaded robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from numpy.typing import NDArray

from continuum_wrench.errors import ConvergenceError, InputError, NonFiniteError, ShapeError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.cosserat import BETA, Equilibrium, WrenchLike, integration_pause

__all__ = ["RodsRobot"]

Array = NDArray[np.float64]
#: the inputs of one span's shot: start disk position (3) and rotation (3), start wrench
#: (6), arc length (1), own start frame (3, loose holes)
_SLOTS = 16


def _hat(u: Array) -> Array:
    """Skew matrices (..., 3, 3) of vectors (..., 3)."""
    z = np.zeros(u.shape[:-1])
    return np.stack(
        [
            np.stack([z, -u[..., 2], u[..., 1]], -1),
            np.stack([u[..., 2], z, -u[..., 0]], -1),
            np.stack([-u[..., 1], u[..., 0], z], -1),
        ],
        -2,
    )


def _expm(theta: Array) -> Array:
    """Rodrigues: rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    a = np.linalg.norm(theta, axis=-1)[..., None, None]
    k = _hat(theta)
    small = a < 1e-8
    a_safe = np.where(small, 1.0, a)
    s = np.where(small, 1.0 - a * a / 6.0, np.sin(a_safe) / a_safe)
    c = np.where(small, 0.5 - a * a / 24.0, (1.0 - np.cos(a_safe)) / (a_safe * a_safe))
    return np.eye(3) + s * k + c * (k @ k)


def _vee_skew(a: Array) -> Array:
    """The rotation-error vector of a near-identity rotation (..., 3, 3): vee((A - A^T) / 2)."""
    return 0.5 * np.stack(
        [a[..., 2, 1] - a[..., 1, 2], a[..., 0, 2] - a[..., 2, 0], a[..., 1, 0] - a[..., 0, 1]],
        -1,
    )


@dataclass
class _Spans:
    """Topology and constants of every span (index s): the rods between consecutive disks."""

    start: Array  # start disk (0 = base plate)
    end: Array  # end disk
    offset: Array  # (S, 3) hole offset in the disk frame (0 for primaries)
    ik: Array  # (S, 3) 1 / (E I, E I, G J)
    iea: Array  # (S,) 1 / E A (0: inextensible)
    force: Array  # (S, 3) distributed force per length (gamma g for primaries)
    length: Array  # (S,) material length of primary spans (nan for secondaries)
    secondary: Array  # (S,) bool
    sec_index: Array  # (S,) index of the secondary span among them (-1 for primaries)
    backbone: Array  # (S,) backbone 3 t + i of a secondary span (-1 for primaries)


@dataclass
class _State:
    pos: Array  # (D + 1, 3) disk positions (row 0: the base plate)
    rot: Array  # (D + 1, 3, 3)
    wrench: Array  # (S, 6) internal wrench [n; m] at every span's start, in {b1}
    ell: Array  # (S_sec,) secondary span arc lengths
    srot: Array  # (S_free, 3, 3) loose holes: each span's start frame in its start disk's

    def pack(self) -> Array:
        return np.concatenate(
            [
                self.pos.ravel(),
                self.rot.ravel(),
                self.wrench.ravel(),
                self.ell.ravel(),
                self.srot.ravel(),
            ]
        )


@dataclass(frozen=True)
class RodsRobot:
    """Every backbone of ``robot`` its own Cosserat rod, coupled by disk holes.

    The same interface as :class:`~continuum_wrench.sim_backend.cosserat.CosseratRobot`
    (``solve``, ``n_segments``; :func:`~continuum_wrench.sim_backend.cosserat.
    solve_by_continuation` and the Cosserat plant work with it).

    Args:
        robot: geometry, E, mass per length (``plant.truth_robot``) and gravity.
        disk_pitch_m: spacer-disk pitch h; each segment gets round(L / h) spans.
        poisson_ratio: nu, G J = E I / (1 + nu).
        steps_per_span: RK4 steps per span.
        axial_stiffness_scale: multiplies every E A (primaries and the secondaries' springs).
        tolerance: convergence when the largest scaled residual is below this (positions in
            m times 1e4, angles in rad times 10, forces in N, moments in N m times 100).
        max_iterations: Newton iterations per solve before :class:`ConvergenceError`.
        hole_fit: 1 tight holes (position, tangent and spin held), 0 loose (position).
    """

    robot: RobotModel
    disk_pitch_m: float = 5e-3
    poisson_ratio: float = 0.33
    steps_per_span: int = 4
    axial_stiffness_scale: float = 1.0
    tolerance: float = 1e-7
    max_iterations: int = 25
    hole_fit: float = 1.0
    _c: dict[str, Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.disk_pitch_m) and self.disk_pitch_m > 0):
            raise InputError(f"disk_pitch_m must be positive, got {self.disk_pitch_m!r}")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise InputError(f"poisson_ratio must be in [0, 0.5), got {self.poisson_ratio!r}")
        if not (isinstance(self.steps_per_span, int) and 1 <= self.steps_per_span <= 100):
            raise InputError(
                f"steps_per_span must be an integer in 1..100, got {self.steps_per_span!r}"
            )
        if not (math.isfinite(self.axial_stiffness_scale) and self.axial_stiffness_scale > 0):
            raise InputError(
                f"axial_stiffness_scale must be positive, got {self.axial_stiffness_scale!r}"
            )
        if self.hole_fit not in (0.0, 1.0):
            raise InputError(
                f"hole_fit must be 0 (loose holes) or 1 (tight holes), got {self.hole_fit!r}"
            )
        segs = self.robot.segments
        n = len(segs)
        r = self.robot.pitch_radius_m
        g = np.asarray(self.robot.gravity_m_s2, float)
        spans_per = [max(1, round(s.length_m / self.disk_pitch_m)) for s in segs]
        first = np.concatenate([[0], np.cumsum(spans_per)])  # disk index of segment bases
        n_disks = int(first[-1])
        ei = [s.bending_stiffness_nm2 for s in segs]
        ea = [
            s.youngs_modulus_pa
            * math.pi
            / 4
            * (s.outer_diameter_m**2 - s.inner_diameter_m**2)
            * self.axial_stiffness_scale
            for s in segs
        ]
        holes = [np.array([r * math.cos(BETA * i), r * math.sin(BETA * i), 0.0]) for i in range(3)]
        rows: list[tuple[Any, ...]] = []
        # primaries: span d (disk d - 1 to d)
        for k in range(n):
            h = segs[k].length_m / spans_per[k]
            ik = (1.0 / ei[k], 1.0 / ei[k], (1.0 + self.poisson_ratio) / ei[k])
            for d in range(int(first[k]) + 1, int(first[k + 1]) + 1):
                f = segs[k].mass_per_length_kg_m * g
                rows.append((d - 1, d, np.zeros(3), ik, 1.0 / ea[k], f, h, False, -1))
        # secondaries (t, i): from the base plate to the end disk of t
        for t in range(n):
            ik = (1.0 / ei[t], 1.0 / ei[t], (1.0 + self.poisson_ratio) / ei[t])
            for i in range(3):
                for d in range(1, int(first[t + 1]) + 1):
                    rows.append(
                        (d - 1, d, holes[i], ik, 0.0, np.zeros(3), math.nan, True, 3 * t + i)
                    )
        cols = list(zip(*rows, strict=True))
        secondary = np.array(cols[7], bool)
        sec_index = np.full(len(rows), -1)
        sec_index[secondary] = np.arange(int(secondary.sum()))
        spans = _Spans(
            start=np.array(cols[0]),
            end=np.array(cols[1]),
            offset=np.array(cols[2], float),
            ik=np.array(cols[3], float),
            iea=np.array(cols[4], float),
            force=np.array(cols[5], float),
            length=np.array(cols[6], float),
            secondary=secondary,
            sec_index=sec_index,
            backbone=np.array(cols[8]),
        )
        n_spans = len(rows)
        n_sec = int(secondary.sum())
        # the secondary spans of each backbone, base to end
        chains = [np.flatnonzero(spans.backbone == b) for b in range(3 * n)]
        l0 = np.repeat(np.cumsum([s.length_m for s in segs]), 3)
        k_axial = np.repeat([ea[t] for t in range(n)], 3) / l0
        # incidence of span starts and ends on disks 1..D (sparse, for the disk balances)
        start_inc = scipy.sparse.csr_matrix(
            (np.ones(n_spans), (spans.start, np.arange(n_spans))), shape=(n_disks + 1, n_spans)
        )[1:]
        end_inc = scipy.sparse.csr_matrix(
            (np.ones(n_spans), (spans.end, np.arange(n_spans))), shape=(n_disks + 1, n_spans)
        )[1:]
        loose = self.hole_fit == 0.0
        free = secondary & loose  # spans whose start frame is their own (loose holes)
        free_index = np.full(n_spans, -1)
        free_index[free] = np.arange(int(free.sum()))
        n_free = int(free.sum())
        n_unknowns = 6 * n_disks + 6 * n_spans + n_sec + 3 * n_free
        c = {
            "loose": loose,
            "free": free,
            "free_index": free_index,
            "S_free": n_free,
            "n": n,
            "D": n_disks,
            "S": n_spans,
            "S_sec": n_sec,
            "m": n_unknowns,
            "spans": spans,
            "chains": chains,
            "first": first,
            "end_disks": first[1:],
            "l0": l0,
            "k_axial": k_axial,
            "start_inc": start_inc,
            "end_inc": end_inc,
            "gamma_g": [s.mass_per_length_kg_m * g for s in segs],
            "lengths": [s.length_m for s in segs],
            "total": float(sum(s.length_m for s in segs)),
            "arc": replace(
                self.robot,
                segments=tuple(replace(s, bend_limit_rad=math.radians(179.0)) for s in segs),
                corrected=False,
            ),
        }
        c["pattern"] = None
        object.__setattr__(self, "_c", c)

    # ------------------------------------------------------------------ constants
    @property
    def n_segments(self) -> int:
        """Number of segments n."""
        return int(self._c["n"])

    @property
    def n_disks(self) -> int:
        """Number of disks (spacers and end disks; the base plate not counted)."""
        return int(self._c["D"])

    @property
    def n_unknowns(self) -> int:
        """Size of the Newton system."""
        return int(self._c["m"])

    @property
    def axial_stiffness_n_m(self) -> Array:
        """E A / l0 (3n,) of every secondary backbone as an axial spring."""
        return np.array(self._c["k_axial"])

    # ------------------------------------------------------------------ state
    def _straight(self) -> _State:
        c = self._c
        d = c["D"]
        sp: _Spans = c["spans"]
        pos = np.zeros((d + 1, 3))
        for k in range(c["n"]):
            a, b = int(c["first"][k]), int(c["first"][k + 1])
            z0 = float(sum(c["lengths"][:k]))
            pos[a + 1 : b + 1, 2] = z0 + np.arange(1, b - a + 1) * c["lengths"][k] / (b - a)
        rot = np.repeat(np.eye(3)[None], d + 1, axis=0)
        ell = (pos[sp.end, 2] - pos[sp.start, 2])[sp.secondary]
        srot = np.repeat(np.eye(3)[None], c["S_free"], axis=0)
        return _State(pos, rot, np.zeros((c["S"], 6)), ell, srot)

    def _apply(self, st: _State, dx: Array) -> tuple[Array, Array, Array, Array, Array]:
        """The state moved by dx (m, B): disk poses (D+1, 3, B) and (B, D+1, 3, 3), span
        wrenches (S, 6, B), secondary lengths (S_sec, B) and the loose spans' start frames
        in their disks' (B, S_free, 3, 3). Row 0 (base plate) fixed."""
        c = self._c
        d, s, b = c["D"], c["S"], dx.shape[1]
        n_sec = c["S_sec"]
        o = 0
        dp = dx[o : o + 3 * d].reshape(d, 3, b)
        o += 3 * d
        dth = dx[o : o + 3 * d].reshape(d, 3, b)
        o += 3 * d
        dw = dx[o : o + 6 * s].reshape(s, 6, b)
        o += 6 * s
        dl = dx[o : o + n_sec]
        o += n_sec
        dphi = dx[o:].reshape(c["S_free"], 3, b)
        srot = st.srot[None] @ _expm(np.moveaxis(dphi, 2, 0))
        pos = np.concatenate([np.zeros((1, 3, b)), st.pos[1:, :, None] + dp], axis=0)
        rinc = _expm(np.moveaxis(dth, 2, 0))  # (B, D, 3, 3)
        rot = np.concatenate(
            [np.broadcast_to(np.eye(3), (b, 1, 3, 3)), st.rot[None, 1:] @ rinc], axis=1
        )
        return pos, rot, st.wrench[:, :, None] + dw, st.ell[:, None] + dl, srot

    def _start_frames(self, rot: Array, srot: Array) -> Array:
        """(B, S, 3, 3) every span's start frame: its start disk's, or for a loose hole's
        span its own (disk frame times srot)."""
        c = self._c
        sp: _Spans = c["spans"]
        r0 = rot[:, sp.start]
        if c["S_free"]:
            r0 = r0.copy()
            r0[:, c["free"]] = r0[:, c["free"]] @ srot
        return r0

    # ------------------------------------------------------------------ integration
    def _shoot(
        self, pos: Array, rot: Array, wrench: Array, ell: Array, srot: Array, g_scale: float
    ) -> tuple[Array, Array, Array, Array]:
        """Integrate every span (S, B lanes) from its start disk; the end p, R, n, m."""
        integration_pause()
        c = self._c
        sp: _Spans = c["spans"]
        s_n = c["S"]
        b = pos.shape[2]
        rs = rot[:, sp.start]  # (B, S, 3, 3)
        p0 = np.moveaxis(pos[sp.start], 2, 0) + np.einsum("bsij,sj->bsi", rs, sp.offset)
        r0 = self._start_frames(rot, srot)
        n = np.moveaxis(wrench[:, :3], 2, 0)  # (B, S, 3)
        m = np.moveaxis(wrench[:, 3:], 2, 0)
        length = np.broadcast_to(sp.length[None, :], (b, s_n)).copy()
        length[:, sp.secondary] = ell.T
        steps = self.steps_per_span
        ds = (length / steps)[..., None]  # (B, S, 1)
        ik = sp.ik[None]
        iea = sp.iea[None]
        f = g_scale * sp.force[None]
        p, r = p0, r0

        def rhs(r: Array, n: Array, m: Array) -> tuple[Array, Array, Array]:
            u = ik * np.einsum("bsji,bsj->bsi", r, m)
            v3 = 1.0 + np.einsum("bsj,bsj->bs", r[..., :, 2], n) * iea
            dp = r[..., :, 2] * v3[..., None]
            dr = r @ _hat(u)
            dm = -np.cross(dp, n)
            return dp, dr, dm

        for _ in range(steps):
            # n(s) = n0 - f s is exact; the stages need n at 0, h/2, h of the step
            n_a, n_b, n_c = n, n - 0.5 * ds * f, n - ds * f
            k1 = rhs(r, n_a, m)
            k2 = rhs(r + 0.5 * ds[..., None] * k1[1], n_b, m + 0.5 * ds * k1[2])
            k3 = rhs(r + 0.5 * ds[..., None] * k2[1], n_b, m + 0.5 * ds * k2[2])
            k4 = rhs(r + ds[..., None] * k3[1], n_c, m + ds * k3[2])
            p = p + ds / 6.0 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            r = r + ds[..., None] / 6.0 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            m = m + ds / 6.0 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            n = n_c
        return p, r, n, m

    # ------------------------------------------------------------------ residuals
    def _residuals(
        self,
        st: _State,
        dx: Array,
        q: Array,
        wrench: WrenchLike,
        g_scale: float,
        control: str = "q",
    ) -> Array:
        """Scaled residuals (m, B) of the states st + dx (module doc)."""
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged trial: rejected
            pos, rot, w, ell, srot = self._apply(st, dx)
            ends = self._shoot(pos, rot, w, ell, srot, g_scale)
            return self._assemble(pos, rot, w, ell, srot, ends, q, wrench, control)

    def _assemble(
        self,
        pos: Array,
        rot: Array,
        w: Array,
        ell: Array,
        srot: Array,
        ends: tuple[Array, Array, Array, Array],
        q: Array,
        wrench: WrenchLike,
        control: str = "q",
    ) -> Array:
        """The residuals (m, B) from the states and their spans' shot ends.

        ``q`` is the actuator positions, or the backbone forces for ``control`` "tau"."""
        c = self._c
        sp: _Spans = c["spans"]
        d_n, s_n = c["D"], c["S"]
        b = pos.shape[2]
        p1, r1, n1, m1 = ends
        re = rot[:, sp.end]  # (B, S, 3, 3)
        hole_end = np.moveaxis(pos[sp.end], 2, 0) + np.einsum("bsij,sj->bsi", re, sp.offset)
        e_pos = p1 - hole_end
        e_rot = _vee_skew(np.swapaxes(re, -1, -2) @ r1)
        # disk balances: the rod pushes +n0 on its start disk and -n1 on its end disk
        n0 = np.moveaxis(w[:, :3], 2, 0)
        m0 = np.moveaxis(w[:, 3:], 2, 0)
        rs = rot[:, sp.start]
        arm0 = np.einsum("bsij,sj->bsi", rs, sp.offset)
        arm1 = np.einsum("bsij,sj->bsi", re, sp.offset)
        mom0 = m0 + np.cross(arm0, n0)
        mom1 = -m1 - np.cross(arm1, n1)
        si, ei = c["start_inc"], c["end_inc"]

        def scatter(inc: Any, v: Array) -> Array:  # (B, S, 3) -> (B, D, 3)
            flat = np.moveaxis(v, 1, 0).reshape(s_n, -1)
            return np.moveaxis((inc @ flat).reshape(d_n, b, 3), 1, 0)

        force = scatter(si, n0) + scatter(ei, -n1)
        moment = scatter(si, mom0) + scatter(ei, mom1)
        tip_r = rot[:, d_n]
        tip_p = np.moveaxis(pos[d_n], 1, 0)
        ext = self._tip_wrenches(wrench, tip_r, tip_p)  # (B, 6)
        force[:, -1] += ext[:, :3]
        moment[:, -1] += ext[:, 3:]
        # the axial force through every interior hole; the length law at the base.
        # The bending and torsion energy density at both ends of every span (the rod's
        # frame is its hole's at both): a frictionless sliding clamp carries the
        # configurational (Eshelby) force [n . t] = W_before - W_after
        r0 = self._start_frames(rot, srot)
        lb0 = np.einsum("bsji,bsj->bsi", r0, m0)
        w0 = 0.5 * np.einsum("bsi,bsi->bs", sp.ik * lb0, lb0)
        lb1 = np.einsum("bsji,bsj->bsi", r1, m1)
        w1 = 0.5 * np.einsum("bsi,bsi->bs", sp.ik * lb1, lb1)
        cont = np.empty((b, c["S_sec"]))
        for bb, chain in enumerate(c["chains"]):
            axis = rot[:, sp.end[chain[:-1]]][..., :, 2]  # (B, m-1, 3)
            cont[:, sp.sec_index[chain[1:]]] = np.einsum(
                "bsj,bsj->bs", n0[:, chain[1:]] - n1[:, chain[:-1]], axis
            ) - (w1[:, chain[:-1]] - w0[:, chain[1:]])
            # the load cell's force: behind the base plate the backbone is straight
            tau = -n0[:, chain[0], 2] - w0[:, chain[0]]
            if control == "tau":  # force control: the backbone force is given
                cont[:, sp.sec_index[chain[0]]] = tau - q[bb]
                continue
            path = ell[sp.sec_index[chain]].sum(axis=0)
            law = path - c["l0"][bb] - q[bb] + tau / c["k_axial"][bb]
            cont[:, sp.sec_index[chain[0]]] = law * c["k_axial"][bb]
        # loose holes: the rod is continuous through them (frame and moment), its base end
        # is guided along the base plate's normal and free to spin
        extra = np.empty((b, c["S_free"], 3))
        if c["S_free"]:
            fi = c["free_index"]
            for chain in c["chains"]:
                e_rot[:, chain[:-1]] = _vee_skew(
                    np.swapaxes(r1[:, chain[:-1]], -1, -2) @ r0[:, chain[1:]]
                )
                extra[:, fi[chain[1:]]] = 100.0 * (m0[:, chain[1:]] - m1[:, chain[:-1]])
                base = chain[0]
                t0 = r0[:, base, :, 2]
                extra[:, fi[base], 0] = 10.0 * t0[:, 0]
                extra[:, fi[base], 1] = 10.0 * t0[:, 1]
                extra[:, fi[base], 2] = 100.0 * np.einsum("bj,bj->b", m0[:, base], t0)
        res = np.concatenate(
            [
                (force * 1.0).reshape(b, -1),
                (moment * (100.0)).reshape(b, -1),
                (e_pos * 1e4).reshape(b, -1),
                (e_rot * 10.0).reshape(b, -1),
                cont,
                extra.reshape(b, -1),
            ],
            axis=1,
        )
        return res.T

    def _tip_wrenches(self, wrench: WrenchLike, rot: Array, pos: Array) -> Array:
        b = rot.shape[0]
        if wrench is None:
            return np.zeros((b, 6))
        if callable(wrench):
            out = np.empty((b, 6))
            for j in range(b):
                if not (np.all(np.isfinite(rot[j])) and np.all(np.isfinite(pos[j]))):
                    out[j] = np.nan
                    continue
                w = np.asarray(wrench(rot[j], pos[j]), float)
                if w.shape != (6,) or not np.all(np.isfinite(w)):
                    raise NonFiniteError(
                        f"the tip-wrench function returned {w!r}; expected 6 finite numbers"
                    )
                out[j] = w
            return out
        return np.broadcast_to(np.asarray(wrench, float), (b, 6))

    # ------------------------------------------------------------------ Jacobian
    def _fd_steps(self) -> Array:
        c = self._c
        d, s = c["D"], c["S"]
        return np.concatenate(
            [
                np.full(3 * d, 1e-8),
                np.full(3 * d, 1e-7),
                np.tile([1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8], s),
                np.full(c["S_sec"], 1e-9),
                np.full(3 * c["S_free"], 1e-7),
            ]
        )

    def _inputs(self) -> Array:
        """(S, 16) the unknowns each span's shot depends on: its start disk's position and
        rotation (-1 for the base plate), its start wrench, its arc length and its own start
        frame (loose holes) (-1: none)."""
        c = self._c
        sp: _Spans = c["spans"]
        d, s_n = c["D"], c["S"]
        out = np.full((s_n, _SLOTS), -1)
        has = sp.start >= 1
        k = np.arange(3)
        out[has, 0:3] = 3 * (sp.start[has, None] - 1) + k
        out[has, 3:6] = 3 * d + 3 * (sp.start[has, None] - 1) + k
        out[:, 6:12] = 6 * d + 6 * np.arange(s_n)[:, None] + np.arange(6)
        out[sp.secondary, 12] = 6 * d + 6 * s_n + sp.sec_index[sp.secondary]
        free = c["free"]
        out[free, 13:16] = 6 * d + 6 * s_n + c["S_sec"] + 3 * c["free_index"][free, None] + k
        return out

    def _shoot_perturbed(
        self, st: _State, g_scale: float
    ) -> tuple[tuple[Array, Array, Array, Array], Array]:
        """Every span shot at the state and with each of its 16 inputs moved by its
        difference step: ends (17, S, ...) (index 0 unperturbed) and the steps (m,)."""
        c = self._c
        m, d, s_n = c["m"], c["D"], c["S"]
        steps = self._fd_steps()
        dx = np.zeros((m, _SLOTS + 1))
        o = 6 * d + 6 * s_n + c["S_sec"]
        blocks = [
            *[np.arange(k, 3 * d, 3) for k in range(3)],
            *[3 * d + np.arange(k, 3 * d, 3) for k in range(3)],
            *[6 * d + np.arange(k, 6 * s_n, 6) for k in range(6)],
            6 * d + 6 * s_n + np.arange(c["S_sec"]),
            *[o + np.arange(k, 3 * c["S_free"], 3) for k in range(3)],
        ]
        for j, cols in enumerate(blocks):
            dx[cols, j + 1] = steps[cols]
        pos, rot, w, ell, srot = self._apply(st, dx)
        return self._shoot(pos, rot, w, ell, srot, g_scale), steps

    def _grouped(
        self,
        st: _State,
        shot: tuple[Array, Array, Array, Array],
        steps: Array,
        groups: list[Array],
        q: Array,
        wrench: WrenchLike,
        control: str = "q",
    ) -> Array:
        """Residuals (m, G) with the columns of each group moved together by their steps
        (no two columns of a group are inputs of one span: each span takes the shot of
        the one input of it that moved, or the unperturbed one)."""
        c = self._c
        m, s_n = c["m"], c["S"]
        if "owners" not in c:
            inputs = self._inputs()
            which = np.zeros(m, int)  # column -> its input slot + 1 in the spans it feeds
            owner: list[list[int]] = [[] for _ in range(m)]
            for j in range(_SLOTS):
                valid = inputs[:, j] >= 0
                which[inputs[valid, j]] = j + 1
                for sp_i in np.flatnonzero(valid):
                    owner[inputs[sp_i, j]].append(int(sp_i))
            c["owners"] = (which, owner)
        which, owner = c["owners"]
        g_n = len(groups)
        dx = np.zeros((m, g_n))
        sel = np.zeros((g_n, s_n), int)
        for g, cols in enumerate(groups):
            dx[cols, g] = steps[cols]
            for col in cols:
                for sp_i in owner[col]:
                    sel[g, sp_i] = which[col]
        span = np.arange(s_n)[None, :]
        ends = tuple(x[sel, span] for x in shot)
        pos, rot, w, ell, srot = self._apply(st, dx)
        return self._assemble(pos, rot, w, ell, srot, ends, q, wrench, control)  # type: ignore[arg-type]

    def _sparsity(self) -> tuple[Any, list[Array]]:
        """The Jacobian's pattern (from differences of every column at a generic state,
        once per model) and a greedy column colouring: columns of one colour share no row."""
        pat = self._c["pattern"]
        if pat is not None:
            return pat
        c = self._c
        m = c["m"]
        rng = np.random.default_rng(1)
        st = self._straight()
        st.pos[1:] += rng.normal(scale=1e-3, size=st.pos[1:].shape)
        st.rot[1:] = st.rot[1:] @ _expm(rng.normal(scale=0.1, size=(c["D"], 3)))
        st.wrench += rng.normal(scale=[1, 1, 1, 1e-2, 1e-2, 1e-2], size=st.wrench.shape)
        st.srot = _expm(rng.normal(scale=0.1, size=(c["S_free"], 3)))
        q = rng.normal(scale=1e-3, size=3 * c["n"])
        wrench = rng.normal(size=6)
        shot, steps = self._shoot_perturbed(st, 1.0)
        base = self._grouped(st, shot, steps, [np.array([], int)], q, wrench)[:, 0]
        rows_of: list[Array] = []
        chunk = 128
        for a in range(0, m, chunk):
            cols = [np.array([j]) for j in range(a, min(m, a + chunk))]
            rs = self._grouped(st, shot, steps, cols, q, wrench)
            for j in range(len(cols)):
                rows_of.append(np.flatnonzero(rs[:, j] != base))
        indptr = np.concatenate([[0], np.cumsum([r.size for r in rows_of])])
        pattern = scipy.sparse.csc_matrix(
            (np.ones(indptr[-1]), np.concatenate(rows_of), indptr), shape=(m, m)
        )
        # columns feeding one span must differ in colour too (one shot per span)
        inputs = self._inputs()
        spans_of: list[list[int]] = [[] for _ in range(m)]
        for s_i, row in enumerate(inputs):
            for col in row[row >= 0]:
                spans_of[int(col)].append(s_i)
        used_rows: list[Array] = []
        used_spans: list[Array] = []
        groups: list[list[int]] = []
        for j in range(m):
            rows, spans = rows_of[j], spans_of[j]
            for g in range(len(groups)):
                if not used_rows[g][rows].any() and not used_spans[g][spans].any():
                    used_rows[g][rows] = True
                    used_spans[g][spans] = True
                    groups[g].append(j)
                    break
            else:
                occ = np.zeros(m, bool)
                occ[rows] = True
                occ_s = np.zeros(c["S"], bool)
                occ_s[spans] = True
                used_rows.append(occ)
                used_spans.append(occ_s)
                groups.append([j])
        pat = (pattern, [np.array(g) for g in groups])
        self._c["pattern"] = pat
        return pat

    def _jacobian(
        self,
        st: _State,
        r0: Array,
        q: Array,
        wrench: WrenchLike,
        g_scale: float,
        control: str = "q",
    ) -> Any:
        pattern, groups = self._sparsity()
        m = self._c["m"]
        with np.errstate(over="ignore", invalid="ignore"):
            shot, steps = self._shoot_perturbed(st, g_scale)
            rs = self._grouped(st, shot, steps, groups, q, wrench, control)
        color = np.empty(m, int)
        for g, cols in enumerate(groups):
            color[cols] = g
        coo = pattern.tocoo()
        vals = (rs[coo.row, color[coo.col]] - r0[coo.row]) / steps[coo.col]
        return scipy.sparse.csc_matrix((vals, (coo.row, coo.col)), shape=(m, m))

    # ------------------------------------------------------------------ Newton
    def _newton(
        self,
        st: _State,
        q: Array,
        wrench: WrenchLike,
        g_scale: float,
        control: str = "q",
        lu: Any = None,
    ) -> tuple[_State, int, float, Any, int]:
        """Newton from st; ``lu`` a factorised Jacobian of a nearby state to start with.

        A kept (stale) factorisation is used as long as each step contracts the simplified
        correction to half (chord iterations, no new Jacobian); otherwise, and for a fresh
        one, damped Newton with Deuflhard's natural monotonicity test. Returns the state,
        iterations, residual, the last factorisation and the Jacobians computed.
        """
        m = self._c["m"]
        zero = np.zeros((m, 1))
        r = self._residuals(st, zero, q, wrench, g_scale, control)[:, 0]
        norm = float(np.max(np.abs(r)))
        it = jacobians = 0
        while norm > self.tolerance:
            if it >= self.max_iterations or not math.isfinite(norm):
                raise ConvergenceError(
                    f"rods Newton did not converge in {it} iterations: largest scaled residual "
                    f"{norm:.3g} (tolerance {self.tolerance:g})"
                )
            fresh = lu is None
            if fresh:
                jac = self._jacobian(st, r, q, wrench, g_scale, control)
                jacobians += 1
                try:
                    lu = scipy.sparse.linalg.splu(jac)
                except RuntimeError as exc:
                    raise ConvergenceError(f"rods Newton: singular Jacobian ({exc})") from None
            dx = -lu.solve(r)
            if not np.all(np.isfinite(dx)):
                if not fresh:
                    lu = None
                    continue
                raise ConvergenceError("rods Newton: singular Jacobian (non-finite step)")
            ndx = float(np.linalg.norm(dx))
            it += 1
            lam = 1.0
            ok = False
            while True:
                trial = self._commit(st, lam * dx)
                r_new = self._residuals(trial, zero, q, wrench, g_scale, control)[:, 0]
                norm_new = float(np.max(np.abs(r_new)))
                if math.isfinite(norm_new):
                    if norm_new <= self.tolerance:
                        ok = True
                        break
                    bar = float(np.linalg.norm(lu.solve(r_new)))
                    if bar <= ((1.0 - 0.25 * lam) if fresh else 0.5) * ndx:
                        ok = True
                        break
                if not fresh:
                    break
                lam *= 0.5
                if lam < 1e-3:
                    break
            if not ok:
                if fresh:
                    raise ConvergenceError(
                        f"rods Newton stalled after {it} iterations: largest scaled residual "
                        f"{norm:.3g} (tolerance {self.tolerance:g})"
                    )
                lu = None  # the kept factorisation no longer contracts: a fresh Jacobian
                continue
            st, r, norm = trial, r_new, norm_new
        return st, it, norm, lu, jacobians

    def _commit(self, st: _State, dx: Array) -> _State:
        pos, rot, w, ell, srot = self._apply(st, dx[:, None])
        return _State(pos[:, :, 0], rot[0], w[:, :, 0], ell[:, 0], srot[0])

    # ------------------------------------------------------------------ solving
    def _check_vector(self, v: Any, name: str, size: int) -> Array:
        arr = np.asarray(v, dtype=float)
        if arr.shape != (size,):
            raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise NonFiniteError(f"{name} must be finite, got {arr!r}")
        return arr

    def solve(
        self, q: Any, wrench: WrenchLike = None, guess: Equilibrium | None = None
    ) -> Equilibrium:
        """Displacement control: the equilibrium for actuator positions q (3n,) in m.

        ``wrench`` as for :meth:`CosseratRobot.solve` (fixed, or a function of the tip pose).
        ``guess`` warm-starts from a previous equilibrium of this model. Without one the
        solve follows a continuation from the straight unloaded robot (q, load and gravity
        scaled together, the step halved on failure). Raises :class:`ConvergenceError`.
        """
        qa = self._check_vector(q, "q", 3 * self.n_segments)
        return self._solve(qa, wrench, guess, "q")

    def solve_forces(
        self, tau: Any, wrench: WrenchLike = None, guess: Equilibrium | None = None
    ) -> Equilibrium:
        """Force control: the equilibrium for given backbone forces tau (3n,) in N."""
        ta = self._check_vector(tau, "tau", 3 * self.n_segments)
        return self._solve(ta, wrench, guess, "tau")

    def _solve(
        self, q: Array, wrench: WrenchLike, guess: Equilibrium | None, control: str
    ) -> Equilibrium:
        if wrench is not None and not callable(wrench):
            wrench = self._check_vector(wrench, "wrench", 6)
        if guess is not None and guess._unknowns.shape == (self._state_size(),):
            st, it, norm, lu, jacs = self._newton(
                self._unpack(guess._unknowns), q, wrench, 1.0, control, guess._jacobian
            )
            return self._equilibrium(st, q, wrench, it, norm, control, lu, jacs)
        return self._continuation(q, wrench, control)

    def _continuation(self, q: Array, wrench: WrenchLike, control: str) -> Equilibrium:
        st = self._straight()
        lam, step, total, halvings = 0.0, 0.25, 0, 0

        def scaled(a: float) -> WrenchLike:
            if wrench is None:
                return None
            if callable(wrench):
                return lambda rot, pos: a * np.asarray(wrench(rot, pos), float)
            return a * np.asarray(wrench, float)

        norm = 0.0
        lu: Any = None
        jacobians = 0
        while lam < 1.0:
            nxt = min(1.0, lam + step)
            try:
                trial, it, norm, lu_new, jacs = self._newton(
                    st, nxt * q, scaled(nxt), nxt, control, lu
                )
            except ConvergenceError:
                halvings += 1
                if halvings > 8:
                    raise
                step *= 0.5
                lu = None
                continue
            st, lam, total, lu = trial, nxt, total + it, lu_new
            jacobians += jacs
            step = min(0.5, 1.5 * step)
        return self._equilibrium(st, q, wrench, total, norm, control, lu, jacobians)

    def _state_size(self) -> int:
        c = self._c
        return 3 * (c["D"] + 1) + 9 * (c["D"] + 1) + 6 * c["S"] + c["S_sec"] + 9 * c["S_free"]

    def _unpack(self, v: Array) -> _State:
        c = self._c
        d1, s = c["D"] + 1, c["S"]
        o = 0
        pos = v[o : o + 3 * d1].reshape(d1, 3)
        o += 3 * d1
        rot = v[o : o + 9 * d1].reshape(d1, 3, 3)
        o += 9 * d1
        w = v[o : o + 6 * s].reshape(s, 6)
        o += 6 * s
        ell = v[o : o + c["S_sec"]]
        o += c["S_sec"]
        srot = v[o:].reshape(c["S_free"], 3, 3)
        return _State(pos.copy(), rot.copy(), w.copy(), ell.copy(), srot.copy())

    def _equilibrium(
        self,
        st: _State,
        q: Array,
        wrench: WrenchLike,
        it: int,
        norm: float,
        control: str,
        lu: Any,
        jacobians: int,
    ) -> Equilibrium:
        c = self._c
        sp: _Spans = c["spans"]
        tau = np.array(
            [self._cell_force(st.wrench[chain[0]], sp.ik[chain[0]]) for chain in c["chains"]]
        )
        lengths = np.array([st.ell[sp.sec_index[chain]].sum() for chain in c["chains"]])
        ends = c["end_disks"]
        tip_r, tip_p = st.rot[-1], st.pos[-1]
        w = self._tip_wrenches(wrench, tip_r[None], tip_p[None])[0].copy()
        base = sp.start == 0
        n0 = st.wrench[base, :3]
        m0 = st.wrench[base, 3:] + np.cross(sp.offset[base], n0)
        return Equilibrium(
            q=q.copy() if control == "q" else None,
            tau=tau,
            base_wrench=np.concatenate([n0.sum(axis=0), m0.sum(axis=0)]),
            wrench=w,
            tip_rot=tip_r.copy(),
            tip_pos=tip_p.copy(),
            disk_rot=st.rot[ends].copy(),
            disk_pos=st.pos[ends].copy(),
            shape=st.pos.copy(),
            lengths=lengths,
            iterations=it,
            jacobians=jacobians,
            residual=norm,
            _unknowns=st.pack(),
            _jacobian=lu,  # the factorised Jacobian (scipy SuperLU) for warm starts
        )

    @staticmethod
    def _cell_force(wrench: Array, ik: Array) -> float:
        """The load cell's force (compression > 0) from the wrench just past the base plate:
        -n_z less the configurational force of the bending there (the base frame is {b1})."""
        m = wrench[3:]
        return float(-wrench[2] - 0.5 * np.sum(ik * m * m))

    def span_states(self, eq: Equilibrium) -> dict[str, Array]:
        """Every disk's pose and every span's start wrench of a solved equilibrium (for
        inspection and tests): ``disk_pos`` (D+1, 3), ``disk_rot`` (D+1, 3, 3),
        ``wrench`` (S, 6), ``secondary_lengths`` (S_sec,)."""
        st = self._unpack(eq._unknowns)
        return {
            "disk_pos": st.pos,
            "disk_rot": st.rot,
            "wrench": st.wrench,
            "secondary_lengths": st.ell,
        }
