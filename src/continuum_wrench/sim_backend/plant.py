"""The simulated robot's physics: the "truth" plant behind the simulated load cells.

Quasi-static and displacement-controlled: the actuator (load-side) positions q, with 0 = the
straight home pose, fix the configuration psi of a *truth* robot. The external load of the
scenario at the probe tip and gravity then fix the backbone forces (eq. 13). The truth robot
is deliberately not the estimator's model:

- corrected kinematics (kappa_t, theta_tc of Table II, eqs. 25-26 as read in MODEL.md), where
  the estimator assumes ideal kinematics unless it is calibrated. The truth uses the smooth
  shape of the correction (``correction_shape="smooth"``: the same kappa eps + theta_c for a
  bent segment, no dead band), so its statics stay regular when the robot leaves or passes
  straight; the MODEL.md dead band would make gravity need unbounded forces there;
- gravity on, with a realistic mass per length: the NiTi tubes (density 6450 kg/m^3) of the
  segment's primary and secondary backbones, the secondary backbones of the distal segments
  that pass through it, and the spacer disks;
- backbone preload from the common mode of each segment's three actuator positions
  (axial stiffness E A / path length), which the estimator must be blind to;
- backbone friction on the way from the segment to the load cell: Coulomb while a backbone
  slides, stiction while it is at rest (the load cell reading sticks until the true force
  moves by more than the static friction), so readings depend on the direction of travel.

Load-cell gain and offset errors, drift, noise, 12-bit quantisation and saturation belong to
the simulated board (``sim_backend.devices.model``), not to this plant.

Scenario tables (all optional)::

    [plant]
    model = "arc"                  # or "cosserat" / "rods": sim_backend.cosserat_plant
                                   # (sim_backend.truth_plant picks one)
    robot = "path/robot.toml"      # truth robot (default: Table II, corrected)
    corrected = true
    gravity = true
    gravity_m_s2 = [0.0, 0.0, -9.81]
    density_kg_m3 = 6450.0
    spacer_disk_mass_kg = 0.15e-3
    spacer_pitch_m = 5e-3
    friction_coulomb_n = 2.94e-3   # 0.3 gram-force
    friction_static_n = 4.41e-3    # 0.45 gram-force
    preload_stiffness = true
    update_period_s = 0.005         # re-solve at most every 5 ms while moving (200 Hz)

    [[load]]                        # a calibration weight on a thread over a pulley
    kind = "weight"
    mass_g = 25.0
    direction = [1.0, 0.0, 0.0]     # unit pull direction in {b1} (default: gravity)
    probe_length_m = 0.025          # probe along the end-disk axis
    start_s = 2.0                   # optional end_s, ramp_s

    [[load]]                        # linear spring contact along a surface normal
    kind = "spring"
    stiffness_n_m = 300.0
    point_m = [0.0, 0.0, 0.1]       # a point of the contact plane
    normal = [0.0, 0.0, -1.0]       # outward normal of the surface (toward the probe)

    [[load]]                        # a palpation dome: see sim_backend.tissue
    kind = "tissue"

    [[load]]
    kind = "wrench"                 # a fixed wrench on the end disk, {b1}
    wrench = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.constants import G0, GRAM_FORCE_N
from continuum_wrench.errors import BadValueError, InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.sim_backend.load_window import TIME_KEYS, TimedLoad, time_window

__all__ = [
    "FRICTION_COULOMB_N",
    "FRICTION_STATIC_N",
    "SHARED_PLANT_KEYS",
    "Load",
    "RobotPlant",
    "RunTimeLoads",
    "arc_options",
    "backbone_friction",
    "check_friction",
    "loads_wrench",
    "plant_table",
    "plant_timing_and_friction",
    "run_time_loads",
    "scenario_loads",
    "scenario_truth_robot",
    "starting_at",
    "truth_robot",
]

#: default backbone friction of every plant (N): Coulomb (sliding) and static (breakaway)
FRICTION_COULOMB_N = 0.3 * GRAM_FORCE_N
FRICTION_STATIC_N = 0.45 * GRAM_FORCE_N


def check_friction(coulomb_n: float, static_n: float) -> tuple[float, float]:
    """(Coulomb, static) friction as floats; InputError unless static >= Coulomb."""
    if static_n < coulomb_n:
        raise InputError("static friction must be at least the Coulomb friction")
    return float(coulomb_n), float(static_n)


#: the ``[plant]`` keys every truth plant reads (:func:`scenario_truth_robot`,
#: :func:`plant_timing_and_friction`); each plant adds its own
SHARED_PLANT_KEYS = (
    "robot",
    "gravity",
    "gravity_m_s2",
    "density_kg_m3",
    "spacer_disk_mass_kg",
    "spacer_pitch_m",
    "friction_coulomb_n",
    "friction_static_n",
    "update_period_s",
)
_PLANT_KEYS = (*SHARED_PLANT_KEYS, "corrected", "preload_stiffness")
_LOAD_KEYS = {
    "weight": ("mass_g", "direction", "probe_length_m"),
    "spring": ("stiffness_n_m", "point_m", "normal", "probe_length_m"),
    "wrench": ("wrench",),
}


@dataclass(frozen=True)
class Load(TimedLoad):
    """One external load of a scenario, active from start_s to end_s (ramped in ramp_s)."""

    kind: str
    start_s: float = 0.0
    end_s: float = math.inf
    ramp_s: float = 0.0
    mass_g: float = 0.0
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    probe_length_m: float = 0.025
    stiffness_n_m: float = 0.0
    point_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    wrench: tuple[float, ...] = (0.0,) * 6

    @staticmethod
    def from_table(table: Mapping[str, Any], where: str, gravity: Sequence[float]) -> Load:
        """A load from a ``[[load]]`` table; unknown keys and bad values rejected by name."""
        if not isinstance(table, Mapping):
            raise BadValueError(f"{where} must be a table, got {schema.show(table)}")
        kind = table.get("kind")
        if kind == "tissue":  # the palpation dome: sim_backend.tissue (same interface)
            from continuum_wrench.sim_backend.tissue import TissueLoad

            return TissueLoad.from_table(table, where)  # type: ignore[return-value]
        if not isinstance(kind, str) or kind not in _LOAD_KEYS:
            kinds = sorted([*_LOAD_KEYS, "tissue"])
            raise BadValueError(f"{where}.kind must be one of {kinds}, got {kind!r}")
        schema.check_keys(table, where, ("kind",), TIME_KEYS + _LOAD_KEYS[kind])
        start, end, ramp = time_window(table, where)
        probe = schema.number(
            table,
            "probe_length_m",
            where,
            default=0.025,
            lo=0.0,
            hi=1.0,
            hint="lengths are in metres",
        )
        if kind == "weight":
            g = np.asarray(gravity, float)
            default_dir = tuple(g / np.linalg.norm(g)) if np.linalg.norm(g) > 0 else (0, 0, -1)
            direction = _unit(
                schema.vector(table, "direction", where, 3, default_dir), f"{where}.direction"
            )
            mass = schema.number(
                table, "mass_g", where, lo=0.0, hi=5000.0, hint="masses are in grams"
            )
            return Load(
                kind, start, end, ramp, mass_g=mass, direction=direction, probe_length_m=probe
            )
        if kind == "spring":
            k = schema.number(table, "stiffness_n_m", where, lo=0.0, hi=1e7)
            point = schema.vector(table, "point_m", where, 3, (0.0, 0.0, 0.0))
            normal = _unit(
                schema.vector(table, "normal", where, 3, (0.0, 0.0, 1.0)), f"{where}.normal"
            )
            return Load(
                kind,
                start,
                end,
                ramp,
                stiffness_n_m=k,
                point_m=point,
                normal=normal,
                probe_length_m=probe,
            )
        w = schema.vector(table, "wrench", where, 6, (0.0,) * 6)
        return Load(kind, start, end, ramp, wrench=w)

    def wrench_on_end_disk(self, t_s: float, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """The wrench (6,) this load applies on the robot, about the end-disk centre, {b1}."""
        s = self.scale(t_s)
        if s == 0.0:
            return np.zeros(6)
        if self.kind == "wrench":
            return s * np.asarray(self.wrench, float)
        arm = self.probe_length_m * rot[:, 2]  # probe along the end-disk axis
        if self.kind == "weight":
            force = s * self.mass_g * 1e-3 * G0 * np.asarray(self.direction, float)
        else:  # spring: push out of the surface while the probe tip is inside it
            tip = pos + arm
            n = np.asarray(self.normal, float)
            depth = float(np.dot(np.asarray(self.point_m, float) - tip, n))
            force = s * self.stiffness_n_m * max(depth, 0.0) * n
        # the moment arm x force, as numpy.cross computes it (the same bits), without its
        # cost per call on 3-vectors
        (a0, a1, a2), (f0, f1, f2) = arm.tolist(), force.tolist()
        return np.array([f0, f1, f2, a1 * f2 - a2 * f1, a2 * f0 - a0 * f2, a0 * f1 - a1 * f0])


def _unit(v: Sequence[float], where: str) -> tuple[float, float, float]:
    a = np.asarray(v, float)
    norm = float(np.linalg.norm(a))
    if norm == 0.0:
        raise BadValueError(f"{where} must be a non-zero vector")
    return tuple((a / norm).tolist())  # type: ignore[return-value]


def truth_robot(
    base: RobotModel | None = None,
    corrected: bool = True,
    gravity: bool = True,
    gravity_m_s2: Sequence[float] = (0.0, 0.0, -9.81),
    density_kg_m3: float = 6450.0,
    spacer_disk_mass_kg: float = 0.15e-3,
    spacer_pitch_m: float = 5e-3,
) -> RobotModel:
    """The truth robot: ``base`` (default Table II) with corrections and realistic mass.

    Mass per length of segment t: NiTi tubes of its primary and 3 secondary backbones plus
    the 3 secondary backbones of every distal segment that run through it, plus the spacer
    disks (one of ``spacer_disk_mass_kg`` every ``spacer_pitch_m``).
    """
    base = base or RobotModel.reference()
    areas = [math.pi / 4 * (s.outer_diameter_m**2 - s.inner_diameter_m**2) for s in base.segments]
    segs = []
    for t, seg in enumerate(base.segments):
        tubes = 4 * areas[t] + 3 * sum(areas[t + 1 :])
        gamma = density_kg_m3 * tubes + spacer_disk_mass_kg / spacer_pitch_m if gravity else 0.0
        # generous bend limits: the plant must follow wherever the actuators push it
        segs.append(replace(seg, mass_per_length_kg_m=gamma, bend_limit_rad=math.radians(179)))
    return replace(
        base,
        segments=tuple(segs),
        corrected=corrected,
        correction_shape="smooth",
        gravity_m_s2=tuple(float(x) for x in gravity_m_s2),
    )  # type: ignore[arg-type]


def backbone_friction(
    held: np.ndarray, tau: np.ndarray, dq: np.ndarray, coulomb_n: float, static_n: float
) -> np.ndarray:
    """Load-cell readings with backbone friction, shared by every truth plant.

    ``held`` are the previous readings, ``tau`` the new true forces and ``dq`` the actuator
    motion since then. Coulomb while sliding (opposing the motion: pushing, dq > 0, reads more
    compression), stiction while at rest (the reading holds until the true force moves by
    more than ``static_n``, then slips to within ``coulomb_n``).
    """
    moving = np.abs(dq) > 1e-10
    sliding = tau + np.sign(dq) * coulomb_n
    slip_hi = held - tau > static_n
    slip_lo = tau - held > static_n
    at_rest = np.where(slip_hi, tau + coulomb_n, np.where(slip_lo, tau - coulomb_n, held))
    return np.where(moving, sliding, at_rest)


class RunTimeLoads:
    """``set_loads`` and ``prepare_loads`` of a plant (``RobotPlant``, ``CosseratPlant``):
    the plant has ``loads``, ``_gravity``, ``_seen_t_ns`` (the last time the board sampled
    it) and ``_lock``."""

    loads: tuple[Load, ...]
    _gravity: tuple[float, ...]
    _seen_t_ns: int
    _lock: Any

    def set_loads(self, tables: Sequence[Mapping[str, Any]]) -> None:
        """Replace the external loads at run time (``[[load]]`` tables of the scenario).

        Their ``start_s`` / ``end_s`` count from now (the last time the board sampled the
        plant), so ``[{"kind": "weight", "mass_g": 25}]`` hangs the weight at once. Bad
        tables raise before anything changes.
        """
        self.prepare_loads(tables)()

    def prepare_loads(self, tables: Sequence[Mapping[str, Any]]) -> Callable[[], None]:
        """:meth:`set_loads` in two steps: the tables are checked now (a bad one raises),
        and the returned call replaces the loads when it is made (a lockstep board makes
        it at the tick the host names: ``DeviceEmulator.at_host_tick``)."""
        loads = run_time_loads(tables, self._gravity)

        def apply() -> None:
            with self._lock:
                self.loads = starting_at(loads, self._seen_t_ns * 1e-9)

        return apply


class RobotPlant(RunTimeLoads):
    """Actuator positions -> measured backbone forces of the truth robot (see module doc).

    Implements the ``Plant`` protocol of ``sim_backend.devices`` and ``truth()``.
    """

    def __init__(
        self,
        robot: RobotModel,
        loads: Sequence[Load] = (),
        friction_coulomb_n: float = FRICTION_COULOMB_N,
        friction_static_n: float = FRICTION_STATIC_N,
        preload_stiffness: bool = True,
        update_period_s: float = 0.005,
        gravity_m_s2: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> None:
        self.friction_coulomb_n, self.friction_static_n = check_friction(
            friction_coulomb_n, friction_static_n
        )
        self.robot = robot
        self.loads = tuple(loads)
        n = robot.n_segments
        areas = np.array(
            [math.pi / 4 * (s.outer_diameter_m**2 - s.inner_diameter_m**2) for s in robot.segments]
        )
        e_mod = np.array([s.youngs_modulus_pa for s in robot.segments])
        path = np.cumsum([s.length_m for s in robot.segments])
        self._axial_n_m = np.repeat(e_mod * areas / path, 3) if preload_stiffness else None
        self._lock = threading.Lock()
        self._last_q: np.ndarray | None = None
        self._last_q_list: list[float] = []
        self._last_key: tuple[Any, ...] | None = None
        self._true_tau = np.zeros(3 * n)
        self._measured = np.zeros(3 * n)
        self._psi = np.array([math.pi / 2, 0.0] * n)
        self._wrench = np.zeros(6)
        self._tip = (np.eye(3), np.array([0.0, 0.0, float(path[-1])]))
        self._first = True
        #: counts the changes of :meth:`truth` (a reader that saw this count has its truth)
        self.truth_version = 0
        self._last_t_ns = -(2**62)
        self._seen_t_ns = 0
        self._gravity = tuple(float(x) for x in gravity_m_s2)
        #: while the actuators move (or a load changes) the equilibrium is re-solved at most
        #: once per update period; in between the last solution is streamed
        self.update_period_ns = int(update_period_s * 1e9)

    # ------------------------------------------------------------------ physics
    def _statics(
        self, q: np.ndarray, t_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """psi, tau (3n: eq. 13 under the scenario's loads at t_s, plus the axial preload of
        each segment's common mode), the tip rotation and position, and the loads' wrench, at
        actuator positions q.

        ``RobotModel.positions_statics`` on Python floats (the kernel of ``estimation``: the
        same math as ``configuration`` and ``statics_terms`` on arrays, equal within
        rounding, tests/sim_plant; about 250 us a solve against 1.6-3 ms for the array code
        on 3-element arrays).
        """
        robot = self.robot
        terms = robot.positions_statics(q)  # psi validated: within the bend limits
        rot = np.array(terms.tip_rot).reshape(3, 3).T  # columns -> rows
        pos = np.array(terms.tip_pos)
        wrench = self.external_wrench(t_s, rot, pos)
        tau = robot.forces_from_positions_statics(terms, wrench)
        if self._axial_n_m is not None:
            tau = tau + self._axial_n_m * np.array(terms.residual)
        return np.array(terms.psi), tau, rot, pos, wrench

    def external_wrench(self, t_s: float, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Sum of the scenario's loads at t_s for the tip pose (rot, pos), about the end disk."""
        return loads_wrench(self.loads, t_s, rot, pos)

    def forces_n(self, t_ns: int, actuator_positions_m: np.ndarray) -> np.ndarray:
        """Backbone forces (3n,) the load cells see, tau positive in compression."""
        q = np.asarray(actuator_positions_m, dtype=float)
        t_s = t_ns * 1e-9
        with self._lock:
            self._seen_t_ns = t_ns
            key = (self.loads, tuple(load.scale(t_s) for load in self.loads))
            if self._last_q is not None and key == self._last_key:
                # the positions as floats: equal as numpy.array_equal has them, cheaper
                if q.tolist() == self._last_q_list:
                    return self._measured.copy()  # nothing moved or changed: stiction holds
                if t_ns - self._last_t_ns < self.update_period_ns:
                    return self._measured.copy()  # quasi-static: re-solve at the update rate
            psi, tau, rot, pos, wrench = self._statics(q, t_s)
            self._update_friction(q, tau)
            self._last_q = q.copy()
            self._last_q_list = q.tolist()
            self._last_key = key
            self._last_t_ns = t_ns
            self._true_tau = tau
            self._psi = psi
            self._wrench = wrench
            self._tip = (rot, pos)
            self.truth_version += 1
            return self._measured.copy()

    def _update_friction(self, q: np.ndarray, tau: np.ndarray) -> None:
        """Coulomb while sliding (opposing the motion), stiction while at rest."""
        if self._first:
            self._measured = tau.copy()
            self._first = False
            return
        assert self._last_q is not None
        self._measured = backbone_friction(
            self._measured, tau, q - self._last_q, self.friction_coulomb_n, self.friction_static_n
        )

    # ------------------------------------------------------------------ truth
    def truth(self) -> dict[str, Any]:
        """What the simulator knows and the estimator must not."""
        with self._lock:
            rot, pos = self._tip
            return {
                "wrench": self._wrench.copy(),
                "psi": self._psi.copy(),
                "tau_true_n": self._true_tau.copy(),
                "tau_measured_n": self._measured.copy(),
                "tip_rotation": rot.copy(),
                "tip_position_m": pos.copy(),
            }


def scenario_loads(scenario: Mapping[str, Any], gravity_m_s2: Sequence[float]) -> list[Load]:
    """The scenario's ``[[load]]`` tables as loads (bad tables rejected by name)."""
    raw = scenario.get("load", [])
    if not isinstance(raw, list):
        raise BadValueError("scenario: [[load]] must be an array of tables")
    return [
        Load.from_table(t, f"scenario [[load]] #{i + 1}", gravity_m_s2) for i, t in enumerate(raw)
    ]


def run_time_loads(
    tables: Sequence[Mapping[str, Any]], gravity_m_s2: Sequence[float]
) -> list[Load]:
    """The ``set_loads`` tables as loads (bad tables raise before anything changes)."""
    return [Load.from_table(t, f"set_loads #{i + 1}", gravity_m_s2) for i, t in enumerate(tables)]


def starting_at(loads: Sequence[Load], now_s: float) -> tuple[Load, ...]:
    """``loads`` with their ``start_s`` / ``end_s`` counted from ``now_s``."""
    return tuple(replace(ld, start_s=ld.start_s + now_s, end_s=ld.end_s + now_s) for ld in loads)


def loads_wrench(loads: Sequence[Load], t_s: float, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Sum of ``loads`` at t_s for the tip pose (rot, pos), about the end-disk centre, {b1}."""
    total = np.zeros(6)
    for load in loads:
        total += load.wrench_on_end_disk(t_s, rot, pos)
    return total


def plant_timing_and_friction(table: Mapping[str, Any], where: str) -> dict[str, float]:
    """The ``[plant]`` keys every truth plant shares: backbone friction and update period."""
    out = {
        "friction_coulomb_n": schema.number(
            table, "friction_coulomb_n", where, default=FRICTION_COULOMB_N, lo=0.0, hi=10.0
        ),
        "friction_static_n": schema.number(
            table, "friction_static_n", where, default=FRICTION_STATIC_N, lo=0.0, hi=10.0
        ),
        "update_period_s": schema.number(
            table, "update_period_s", where, default=0.005, lo=0.0, hi=1.0
        ),
    }
    if out["friction_static_n"] < out["friction_coulomb_n"]:
        raise BadValueError(
            f"{where}.friction_static_n = {out['friction_static_n']:g} must be at least "
            f"friction_coulomb_n = {out['friction_coulomb_n']:g}"
        )
    return out


def scenario_truth_robot(
    table: Mapping[str, Any], where: str, n_segments: int, *, corrected: bool
) -> tuple[RobotModel, tuple[float, ...]]:
    """The truth robot and gravity of a ``[plant]`` table (keys shared by both plants)."""
    base = RobotModel.from_toml(table["robot"]) if "robot" in table else RobotModel.reference()
    if base.n_segments != n_segments:
        raise BadValueError(
            f"{where}: the truth robot has {base.n_segments} segments but the simulated board "
            f"is configured for {n_segments}"
        )
    gravity_vec = schema.vector(table, "gravity_m_s2", where, 3, (0.0, 0.0, -9.81))
    robot = truth_robot(
        base,
        corrected=corrected,
        gravity=schema.boolean(table, "gravity", where, True),
        gravity_m_s2=gravity_vec,
        density_kg_m3=schema.number(table, "density_kg_m3", where, default=6450.0, lo=0.0, hi=3e4),
        spacer_disk_mass_kg=schema.number(
            table, "spacer_disk_mass_kg", where, default=0.15e-3, lo=0.0, hi=0.1
        ),
        spacer_pitch_m=schema.number(
            table, "spacer_pitch_m", where, default=5e-3, lo=1e-4, hi=1.0, lo_open=True
        ),
    )
    return robot, gravity_vec


def plant_table(scenario: Mapping[str, Any]) -> tuple[str, Mapping[str, Any], str]:
    """The truth plant's kind, its ``[plant]`` table and the name errors use for it."""
    table = scenario.get("plant", {})
    where = "scenario [plant]"
    if not isinstance(table, Mapping):
        raise BadValueError(f"{where} must be a table, got {type(table).__name__}")
    model = schema.string(table, "model", where, "arc")
    if model not in ("arc", "cosserat", "rods"):
        raise BadValueError(f"{where}.model must be 'arc', 'cosserat' or 'rods', got {model!r}")
    return model, table, where


def arc_options(n_segments: int, scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The arguments of :class:`RobotPlant` for a scenario (every key checked by name)."""
    _, table, where = plant_table(scenario)
    table = {k: v for k, v in table.items() if k != "model"}
    schema.check_keys(table, where, (), _PLANT_KEYS)
    robot, gravity_vec = scenario_truth_robot(
        table, where, n_segments, corrected=schema.boolean(table, "corrected", where, True)
    )
    timing = plant_timing_and_friction(table, where)
    return {
        "robot": robot,
        "loads": scenario_loads(scenario, gravity_vec),
        "preload_stiffness": schema.boolean(table, "preload_stiffness", where, True),
        **timing,
        "gravity_m_s2": gravity_vec,
    }
