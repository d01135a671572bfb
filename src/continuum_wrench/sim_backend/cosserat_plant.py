"""The Cosserat-rod truth plant of the simulated rig (``[plant] model = "cosserat"``).

The same interface as :class:`~continuum_wrench.sim_backend.plant.RobotPlant` (``forces_n``,
``truth``, ``set_loads``; the scenario's ``[[load]]`` tables and the same backbone friction),
but the equilibrium comes from the static Cosserat model of ``sim_backend.cosserat`` instead
of the estimator's own circular-arc model: the actuators hold their positions and the
backbones deflect, stretch and twist under the load and gravity.

A solve takes milliseconds (``benchmarks/bench_cosserat.py``), longer than a 1 kHz sample
period, so by default a background thread re-solves whenever the actuator positions or the
loads change (the latest request wins, at most one solve per ``update_period_s``) while
``forces_n`` keeps returning the readings of the latest equilibrium at once. With
``background = false`` the solve runs inline, at most once per update period of sample
time (deterministic, for tests and studies). A solve that does not converge, even with
continuation from the last equilibrium, raises :class:`ConvergenceError` (from the next
``forces_n`` call when it happened in the background) and stays latched: the plant never
streams a wrong equilibrium silently.

Scenario keys (``[plant]``, all optional besides ``model``)::

    model = "cosserat"
    robot = "path/robot.toml"        # geometry (default Table II); corrections unused
    gravity = true
    gravity_m_s2 = [0.0, 0.0, -9.81]
    density_kg_m3 = 6450.0           # masses as the arc plant's truth robot
    spacer_disk_mass_kg = 0.15e-3
    spacer_pitch_m = 5e-3
    friction_coulomb_n = 2.94e-3
    friction_static_n = 4.41e-3
    update_period_s = 0.005
    poisson_ratio = 0.33
    steps_per_segment = 10
    axial_stiffness_scale = 1.0
    torsional_stiffness_scale = 1.0
    hole_fit = 0.5                   # optional, 0..1: the physically valid model (helix
                                     # terms, G J from the disk design at spacer_pitch_m);
                                     # absent: the first-order model (docs/cosserat.md)
    background = true

The URL ``sim://?plant=cosserat&hole_fit=F`` sets ``hole_fit``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.errors import BadValueError, ConvergenceError, InputError
from continuum_wrench.sim_backend.cosserat import (
    CosseratRobot,
    Equilibrium,
    pause_between_integrations,
    solve_by_continuation,
)
from continuum_wrench.sim_backend.plant import (
    FRICTION_COULOMB_N,
    FRICTION_STATIC_N,
    SHARED_PLANT_KEYS,
    Load,
    RunTimeLoads,
    backbone_friction,
    check_friction,
    loads_wrench,
    plant_timing_and_friction,
    scenario_loads,
    scenario_truth_robot,
)
from continuum_wrench.sim_backend.rods import RodsRobot

__all__ = [
    "CosseratPlant",
    "cosserat_options",
    "cosserat_plant_from_scenario",
    "hole_fit_options",
    "rods_options",
    "rods_plant_from_scenario",
]

#: the background solver sleeps this long before each integration (about 0.5-1 ms of
#: work) so that the board's sample thread gets the GIL
_YIELD_S = 2e-4


def _yield_gil() -> None:
    time.sleep(_YIELD_S)


_KEYS = (
    "model",
    *SHARED_PLANT_KEYS,
    "poisson_ratio",
    "steps_per_segment",
    "axial_stiffness_scale",
    "torsional_stiffness_scale",
    "hole_fit",
    "background",
)


class CosseratPlant(RunTimeLoads):
    """Actuator positions -> measured backbone forces of the Cosserat robot (module doc).

    Implements the ``Plant`` protocol of ``sim_backend.devices``, ``truth()`` and
    ``set_loads()``. ``stats()`` reports the solves (count, failures, time, update rate).
    """

    def __init__(
        self,
        model: CosseratRobot | RodsRobot,
        loads: Sequence[Load] = (),
        friction_coulomb_n: float = FRICTION_COULOMB_N,
        friction_static_n: float = FRICTION_STATIC_N,
        update_period_s: float = 0.005,
        background: bool = True,
        gravity_m_s2: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> None:
        self.friction_coulomb_n, self.friction_static_n = check_friction(
            friction_coulomb_n, friction_static_n
        )
        if not (math.isfinite(update_period_s) and update_period_s >= 0.0):
            raise InputError(f"update_period_s must be >= 0, got {update_period_s!r}")
        self.model = model
        self.loads = tuple(loads)
        self.update_period_ns = int(update_period_s * 1e9)
        self.background = bool(background)
        self._gravity = tuple(float(x) for x in gravity_m_s2)
        n = model.n_segments
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._seen_t_ns = 0
        self._pending: tuple[int, np.ndarray, tuple[Any, ...]] | None = None
        self._inflight = False
        self._error: ConvergenceError | None = None
        self._closed = False
        self._thread: threading.Thread | None = None
        self._solves = 0
        self._failures = 0
        self._solve_s = 0.0
        self._solve_max_s = 0.0
        self._first_solve_wall: float | None = None
        self._last_solve_wall = 0.0
        # the home pose (q = 0) with the loads active at t = 0, solved now (cold start)
        q0 = np.zeros(3 * n)
        eq = self._solve_to(q0, 0.0, None)
        self._eq = eq
        self._psi = eq.equivalent_psi()
        self._solved_q = q0
        self._solved_key = self._key(0.0)
        self._solved_t_ns = 0
        self._measured = eq.tau.copy()
        #: counts the changes of :meth:`truth` (a reader that saw this count has its truth)
        self.truth_version = 0

    # ------------------------------------------------------------------ loads
    def _key(self, t_s: float) -> tuple[Any, ...]:
        return (self.loads, tuple(load.scale(t_s) for load in self.loads))

    def external_wrench(self, t_s: float, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Sum of the loads at t_s for the tip pose (rot, pos), about the end-disk centre."""
        return loads_wrench(self.loads, t_s, rot, pos)

    # ------------------------------------------------------------------ solving
    def _solve_to(self, q: np.ndarray, t_s: float, prev: Equilibrium | None) -> Equilibrium:
        """The equilibrium at q and the loads at t_s, by continuation from ``prev``.

        See :func:`~continuum_wrench.sim_backend.cosserat.solve_by_continuation`.
        """
        loads = self.loads

        def target(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
            return loads_wrench(loads, t_s, rot, pos)

        started = time.perf_counter()
        try:
            return solve_by_continuation(self.model, q, target, prev)
        finally:
            dt = time.perf_counter() - started
            self._solve_s += dt
            self._solve_max_s = max(self._solve_max_s, dt)
            self._solves += 1

    def _store(self, eq: Equilibrium, q: np.ndarray, key: tuple[Any, ...], t_ns: int) -> None:
        """Take a new equilibrium (lock held): friction from the actuator motion since the last."""
        self._measured = backbone_friction(
            self._measured,
            eq.tau,
            q - self._solved_q,
            self.friction_coulomb_n,
            self.friction_static_n,
        )
        self._eq = eq
        self._psi = eq.equivalent_psi()
        self._solved_q = q.copy()
        self._solved_key = key
        self._solved_t_ns = t_ns
        self.truth_version += 1

    def forces_n(self, t_ns: int, actuator_positions_m: np.ndarray) -> np.ndarray:
        """Backbone forces (3n,) the load cells see, tau positive in compression."""
        q = np.asarray(actuator_positions_m, dtype=float)
        if q.shape != self._solved_q.shape or not np.all(np.isfinite(q)):
            raise InputError(
                f"actuator positions must be {self._solved_q.shape[0]} finite numbers, got {q!r}"
            )
        t_s = t_ns * 1e-9
        with self._lock:
            if self._error is not None:
                raise self._error
            self._seen_t_ns = t_ns
            key = self._key(t_s)
            if key == self._solved_key and np.array_equal(q, self._solved_q):
                self._pending = None
                return self._measured.copy()  # nothing moved or changed: stiction holds
            if self.background:
                self._pending = (t_ns, q.copy(), key)
                if self._thread is None:
                    self._thread = threading.Thread(
                        target=self._worker, name="cosserat-plant", daemon=True
                    )
                    self._thread.start()
                self._wake.notify()
                return self._measured.copy()
            if t_ns - self._solved_t_ns < self.update_period_ns:
                return self._measured.copy()  # quasi-static: re-solve at the update rate
            prev = self._eq
        try:
            eq = self._solve_to(q, t_s, prev)
        except ConvergenceError as exc:
            with self._lock:
                self._failures += 1
                self._error = exc  # latched, as in the background
            raise
        with self._lock:
            self._note_wall()
            self._store(eq, q, key, t_ns)
            return self._measured.copy()

    def _note_wall(self) -> None:
        now = time.monotonic()
        if self._first_solve_wall is None:
            self._first_solve_wall = now
        self._last_solve_wall = now

    def _worker(self) -> None:
        period_s = self.update_period_ns * 1e-9
        last = -math.inf
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                wait = last + period_s - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)  # at most one solve per update period
            with self._lock:
                if self._pending is None:
                    continue
                t_ns, q, key = self._pending
                self._pending = None
                self._inflight = True
                prev = self._eq
            last = time.monotonic()
            try:
                with pause_between_integrations(_yield_gil):
                    eq = self._solve_to(q, t_ns * 1e-9, prev)
            except ConvergenceError as exc:
                with self._lock:
                    self._failures += 1
                    self._error = exc
                    self._inflight = False
                return
            with self._lock:
                self._note_wall()
                self._store(eq, q, key, t_ns)
                self._inflight = False

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Block until the background solver has no request left (True) or timeout (False).

        Raises the solver's :class:`ConvergenceError` if it failed.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self._error is not None:
                    raise self._error
                if self._pending is None and not self._inflight:
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.0005)

    def close(self) -> None:
        """Stop the background solver (idempotent)."""
        with self._wake:
            self._closed = True
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # ------------------------------------------------------------------ truth
    def truth(self) -> dict[str, Any]:
        """What the simulator knows and the estimator must not (keys as RobotPlant's).

        ``psi`` is the equivalent-arc configuration of the solved shape
        (:meth:`Equilibrium.equivalent_psi`).
        """
        with self._lock:
            eq = self._eq
            return {
                "wrench": eq.wrench.copy(),
                "psi": self._psi.copy(),
                "tau_true_n": eq.tau.copy(),
                "tau_measured_n": self._measured.copy(),
                "tip_rotation": eq.tip_rot.copy(),
                "tip_position_m": eq.tip_pos.copy(),
            }

    def equilibrium(self) -> Equilibrium:
        """The latest solved equilibrium (shape, base wrench, solver counts)."""
        with self._lock:
            return self._eq

    def stats(self) -> dict[str, float]:
        """Solver counters: solves, failures, mean and max solve time, update rate reached."""
        with self._lock:
            span = (
                self._last_solve_wall - self._first_solve_wall
                if self._first_solve_wall is not None
                else 0.0
            )
            return {
                "solves": float(self._solves),
                "failures": float(self._failures),
                "solve_mean_ms": 1e3 * self._solve_s / max(self._solves, 1),
                "solve_max_ms": 1e3 * self._solve_max_s,
                "solve_rate_hz": self._solves / self._solve_s if self._solve_s > 0 else 0.0,
                "active_span_s": span,
            }


def cosserat_options(n_segments: int, scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The checked ``[plant]`` (model = "cosserat") and ``[[load]]`` values of a scenario."""
    table = scenario.get("plant", {})
    where = "scenario [plant] (model = 'cosserat')"
    schema.check_keys(table, where, (), _KEYS)
    robot, gravity_vec = scenario_truth_robot(table, where, n_segments, corrected=False)
    steps = schema.number(table, "steps_per_segment", where, default=10, lo=1, hi=1000)
    if steps != int(steps):
        raise BadValueError(f"{where}.steps_per_segment must be an integer, got {steps!r}")
    return {
        "robot": {
            "robot": robot,
            "poisson_ratio": schema.number(
                table, "poisson_ratio", where, default=0.33, lo=0.0, hi=0.49
            ),
            "steps_per_segment": int(steps),
            "axial_stiffness_scale": schema.number(
                table, "axial_stiffness_scale", where, default=1.0, lo=1e-3, hi=1e6
            ),
            "torsional_stiffness_scale": schema.number(
                table, "torsional_stiffness_scale", where, default=1.0, lo=1e-3, hi=1e6
            ),
            **hole_fit_options(table, where),
        },
        "loads": scenario_loads(scenario, gravity_vec),
        "background": schema.boolean(table, "background", where, True),
        "gravity_m_s2": gravity_vec,
        **plant_timing_and_friction(table, where),
    }


def hole_fit_options(table: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``hole_fit`` (absent: None) and the disk pitch it uses (``spacer_pitch_m``)."""
    if "hole_fit" not in table:
        return {}
    return {
        "hole_fit": schema.number(table, "hole_fit", where, lo=0.0, hi=1.0),
        "disk_pitch_m": schema.number(
            table, "spacer_pitch_m", where, default=5e-3, lo=1e-4, hi=1.0, lo_open=True
        ),
    }


def cosserat_plant_from_scenario(
    n_segments: int, scenario: Mapping[str, Any] | None
) -> CosseratPlant:
    """Build the Cosserat truth plant from a scenario mapping (module doc for the keys)."""
    opts = cosserat_options(n_segments, scenario or {})
    robot = opts.pop("robot")
    model = CosseratRobot(robot.pop("robot"), **robot)
    return CosseratPlant(model, opts.pop("loads"), **opts)


_ROD_KEYS = (
    "model",
    *SHARED_PLANT_KEYS,
    "poisson_ratio",
    "steps_per_span",
    "axial_stiffness_scale",
    "hole_fit",
    "background",
)


def rods_options(n_segments: int, scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The checked ``[plant]`` (model = "rods") and ``[[load]]`` values of a scenario.

    Keys as the Cosserat plant's but ``steps_per_span`` (RK4 steps between two disks,
    default 4) instead of ``steps_per_segment`` and no ``torsional_stiffness_scale`` (the
    rods' torsion follows from the tubes and the disks). The disks sit at
    ``spacer_pitch_m``; their holes are tight (``hole_fit`` 1, the default) or loose (0).
    """
    table = scenario.get("plant", {})
    where = "scenario [plant] (model = 'rods')"
    schema.check_keys(table, where, (), _ROD_KEYS)
    robot, gravity_vec = scenario_truth_robot(table, where, n_segments, corrected=False)
    steps = schema.number(table, "steps_per_span", where, default=4, lo=1, hi=100)
    if steps != int(steps):
        raise BadValueError(f"{where}.steps_per_span must be an integer, got {steps!r}")
    fit = schema.number(table, "hole_fit", where, default=1.0, lo=0.0, hi=1.0)
    if fit not in (0.0, 1.0):
        raise BadValueError(
            f"{where}.hole_fit = {table['hole_fit']!r}: the rods truth has tight holes "
            "(1: position, tangent and spin held at every disk) or loose ones (0: position)"
        )
    return {
        "robot": {
            "robot": robot,
            "disk_pitch_m": schema.number(
                table, "spacer_pitch_m", where, default=5e-3, lo=1e-4, hi=1.0, lo_open=True
            ),
            "poisson_ratio": schema.number(
                table, "poisson_ratio", where, default=0.33, lo=0.0, hi=0.49
            ),
            "steps_per_span": int(steps),
            "axial_stiffness_scale": schema.number(
                table, "axial_stiffness_scale", where, default=1.0, lo=1e-3, hi=1e6
            ),
            "hole_fit": fit,
        },
        "loads": scenario_loads(scenario, gravity_vec),
        "background": schema.boolean(table, "background", where, True),
        "gravity_m_s2": gravity_vec,
        **plant_timing_and_friction(table, where),
    }


def rods_plant_from_scenario(n_segments: int, scenario: Mapping[str, Any] | None) -> CosseratPlant:
    """The plant of :class:`CosseratPlant` on the rods truth (``sim_backend.rods``)."""
    opts = rods_options(n_segments, scenario or {})
    robot = opts.pop("robot")
    model = RodsRobot(robot.pop("robot"), **robot)
    return CosseratPlant(model, opts.pop("loads"), **opts)
