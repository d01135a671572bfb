"""The palpation run (``continuum-wrench palpate``): plan, palpate each point with a
:class:`~continuum_wrench.experiments.palpation.press.PressController`, write the outputs.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.constants import G0
from continuum_wrench.errors import BadValueError, ContinuumWrenchError
from continuum_wrench.experiments.palpation.output import write_outputs
from continuum_wrench.experiments.palpation.plan import (
    DEFAULT_SCAN_TOML,
    PalpationOptions,
    PalpationPlan,
    PointPlan,
    min_clearance_m,
    plan_scan,
    sweep_clearance,
)
from continuum_wrench.experiments.palpation.press import PressController, _Stream
from continuum_wrench.experiments.palpation.results import (
    PointResult,
    _event_record,
    _mark_faulted,
    _nan_to_none,
    point_result,
)
from continuum_wrench.experiments.session import Session, SessionOptions
from continuum_wrench.progress import Progress

__all__ = ["run_palpation", "run_palpation_sync", "uncalibrated_warning"]

#: the simulated board's host-heartbeat watchdog in a palpation session (unless the
#: scenario sets it)
SIM_HOST_HEARTBEAT_S = 2.0
#: the stale-sample and loop-overrun budget of a palpation session on a simulated rig
SIM_STALE_AFTER_S = 5.0
#: configuration-space moves take this many times the shortest duration the limits allow
MOVE_SLOWDOWN = 2.0


async def _stream(session: Session, q_path: np.ndarray, duration_s: float) -> None:
    """Stream a free-space joint path (no contact expected), then wait for the actuators."""
    svc = session.service
    assert svc is not None and session.backend is not None
    # from the last accepted setpoints, not the (lagging) measured positions
    last = session.backend.last_setpoints_m
    start = np.asarray(last or session.backend.device.positions_m, float)
    ctrl = _Stream(q_path, duration_s, start)
    svc.attach_controller(ctrl)
    try:
        while not ctrl.done:
            session._svc()  # raises if the loop stopped
            if svc.holding:
                return
            await asyncio.sleep(0.005)
        await session.wait_samples(5)
        await session.wait_arrived()  # the actuators lag the commands
    finally:
        svc.attach_controller(None)


async def _palpate_point(session: Session, plan: PalpationPlan, pp: PointPlan) -> PointResult:
    """Run a :class:`PressController` at one point (from its standoff pose) to its end."""
    svc = session.service
    assert svc is not None and session.backend is not None
    assert pp.line_psi is not None and pp.psi_standoff is not None
    model = session.model
    last = session.backend.last_setpoints_m
    q0 = np.asarray(last if last is not None else model.joint_values(pp.psi_standoff), float)
    ctrl = PressController(plan, pp, q0, model.joint_values(pp.line_psi))
    svc.attach_controller(ctrl)
    try:
        while not ctrl.finished and not svc.holding:
            session._svc()  # raises if the loop stopped
            await asyncio.sleep(0.005)
    finally:
        svc.attach_controller(None)
    res = point_result(model, plan, ctrl)
    if res.fault is None and svc.holding:
        _mark_faulted(res, "MOTION_HELD", _held_text(session))
    return res


def _held_text(session: Session) -> str:
    """Why the service holds motion: its hold codes and the board's fault, if any."""
    assert session.service is not None and session.backend is not None
    why = ", ".join(session.service.hold_reasons)
    fault = session.backend.device.last_fault
    if "DEVICE_FAULT" in session.service.hold_reasons and fault is not None:
        where = "" if fault.actuator == 255 else f" on actuator {fault.actuator}"
        why += f": the board faulted {fault.fault.name}{where}"
    return f"motion held ({why})"


def uncalibrated_warning(o: PalpationOptions) -> str | None:
    """The warning of a run without a calibration file (None with one)."""
    if o.calibration_path is not None:
        return None
    return (
        "no --calibration: the model's ideal kinematics put the probe tip millimetres from "
        "where the robot is, so contacts, depths and stiffness are off (run bench + "
        "calibrate first)"
    )


async def run_palpation(o: PalpationOptions) -> dict[str, Any]:
    """Plan, palpate and write the outputs; returns the summary.

    A fault at a point (its controller's, or any hold of the service) ends the scan; the
    summary's ``fault`` names it and everything measured so far is written.
    """
    from continuum_wrench.experiments.bench import DEFAULT_SIM_SCENARIO
    from continuum_wrench.experiments.session import is_simulated

    plan = o.plan
    out = Path(o.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario: Any = o.scenario
    if is_simulated(o.backend_url):
        base: dict[str, Any] = dict(DEFAULT_SIM_SCENARIO)
        if isinstance(scenario, Mapping):
            base = dict(scenario)
        elif scenario is not None:
            from continuum_wrench.daq.rig import load_scenario_text

            base = schema.loads_toml(load_scenario_text(scenario)[1], f"scenario {scenario}")
        tissue_load = {"kind": "tissue", "probe_length_m": plan.probe_length_m}
        tissue_load.update(plan.tissue_table)
        loads = base.get("load", [])
        if not isinstance(loads, list):
            raise BadValueError(
                f"scenario {scenario}: [load] must be an array of tables ([[load]])"
            )
        device = base.get("device", {})
        if not isinstance(device, Mapping):
            raise BadValueError(f"scenario {scenario}: [device] must be a table")
        # on real time the board's watchdog must tolerate the host stalls the session does
        # (2 s; its default, 50 ms, faulted HOST_HEARTBEAT_LOST on a loaded machine)
        device = {"host_heartbeat_timeout_s": SIM_HOST_HEARTBEAT_S, **device}
        scenario = {**base, "device": device, "load": [*loads, tissue_load]}
    session = Session(
        SessionOptions(
            backend_url=o.backend_url,
            config_path=o.config_path,
            calibration_path=o.calibration_path,
            estimator=o.estimator,
            record_path=None if o.dry_run else out / "palpation.mcap",
            scenario=scenario,
            enable_motion=o.enable_motion,
            attachments={"scan_plan.toml": plan.text or DEFAULT_SCAN_TOML},
            run_params={"experiment": "palpation"},
            # the press decides from the samples whatever their age (PressController), so
            # on a simulated rig sharing a loaded machine a loop up to SIM_STALE_AFTER_S
            # behind slows the scan down instead of holding it (LOOP_OVERRUN at 2 s)
            **({"stale_after_s": SIM_STALE_AFTER_S} if is_simulated(o.backend_url) else {}),
        )
    )
    model = session.model
    start = np.radians(np.asarray(o.start_psi_deg, float))
    points = await asyncio.to_thread(plan_scan, model, plan, start)
    results = [
        PointResult(p, status="not_run" if p.reachable else "unreachable", note=p.reason)
        for p in points
    ]
    fault: dict[str, Any] | None = None
    if not o.dry_run and any(p.reachable for p in points):
        bar = Progress("palpate", len(points), unit="points", quiet=not o.progress)
        async with session, bar:
            first = True
            for k, pp in enumerate(points):
                if not pp.reachable:
                    _event(session, "PALPATE_SKIP", f"point {k}: {pp.reason}", "warn")
                    bar.advance(text=f"point {k + 1} unreachable")
                    continue
                bar.note(f"point {k + 1}/{len(points)}")
                svc = session.service
                assert svc is not None
                try:
                    why = await _goto_standoff(session, plan, pp, first)
                    first = False
                    if why:
                        _mark_faulted(results[k], "PALPATE_NO_SAFE_MOVE", why)
                    elif svc.holding:
                        _mark_faulted(results[k], "MOTION_HELD", _held_text(session))
                    else:
                        results[k] = await _palpate_point(session, plan, pp)
                except ContinuumWrenchError as exc:  # a move aborted, the link was lost
                    if svc.holding:  # a move the service's hold aborted: name the hold
                        _mark_faulted(results[k], "MOTION_HELD", _held_text(session))
                    else:
                        _mark_faulted(results[k], "PALPATE_FAILED", f"{type(exc).__name__}: {exc}")
                r = results[k]
                bar.advance(text=f"point {k + 1}/{len(points)} {r.status}")
                _event(session, "PALPATE_POINT", json.dumps(_event_record(r)))
                if r.fault is not None:
                    fault = {
                        "point": k,
                        "code": r.fault[0],
                        "text": r.fault[1],
                        "max_depth_mm": _nan_to_none(r.max_depth_m * 1e3),
                        "depth_limit_mm": plan.depth_limit_m * 1e3,
                        "max_force_g": _nan_to_none(r.max_force_n / G0 * 1e3),
                        "force_limit_g": plan.force_limit_n / G0 * 1e3,
                    }
                    _event(session, "PALPATE_FAULT", r.fault[1], "error")
                    break
    summary = write_outputs(o, plan, model, results)
    summary["fault"] = fault
    warn = uncalibrated_warning(o)
    summary["calibrated"] = warn is None
    summary["warnings"] = [warn] if warn else []
    (out / "palpation.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _event(session: Session, code: str, text: str, level: str = "info") -> None:
    """An ``/events`` record, if the loop still runs (a fault may have stopped it)."""
    with contextlib.suppress(ContinuumWrenchError):
        session.event(code, text, level)


async def _goto_standoff(session: Session, plan: PalpationPlan, pp: PointPlan, first: bool) -> str:
    """Move to the point's standoff pose the planned way (``_plan_way``); the first move
    starts where the robot is, so its clearance is checked now. "" when there, else why
    not (nothing moved)."""
    assert pp.psi_standoff is not None
    model = session.model
    if pp.path_psi and not first:
        session.event(
            "PALPATE_PATH",
            f"point {pp.index}: smoothed path {pp.path_length_m * 1e3:.1f} mm at retract "
            f"{pp.path_retract_m * 1e3:.1f} mm, max curvature {pp.path_kappa_max:.1f} 1/m "
            f"(bound met: {pp.path_feasible})",
        )
        q_path = model.joint_values(np.array(pp.path_psi))
        await _stream(session, q_path, 1.875 * pp.path_length_m / plan.path_speed_m_s + 0.2)
        return ""
    via = list(pp.move_via) or [pp.psi_standoff]
    if first:
        assert session.backend is not None
        here = model.configuration(np.asarray(session.backend.device.positions_m, float))
        need = min_clearance_m(plan)
        if sweep_clearance(model, plan, here, pp.psi_standoff) >= need:
            via = [pp.psi_standoff]
        elif len(via) < 2 or sweep_clearance(model, plan, here, via[0]) < need:
            return (
                f"no way from the robot's pose to point {pp.index} keeps the probe "
                f"{need * 1e3:.1f} mm clear of the tissue: nothing moved"
            )
    session.event(
        "PALPATE_PATH",
        f"point {pp.index}: configuration-space move{'s' if len(via) > 1 else ''}"
        + (" through the park pose over the apex" if len(via) > 1 else ""),
    )
    for psi in via:
        await session.move_to(psi, _move_duration(session, plan, psi))
    return ""


def _move_duration(session: Session, plan: PalpationPlan, psi: np.ndarray) -> float:
    """A configuration-space move at half the fastest the actuator limits allow (at least
    ``move_duration_s``): the service's moves follow the wall clock, so after a stall of the
    host the next setpoint jumps ahead, and at full speed a 0.1 s stall is more than the
    board's 1 mm following-error limit (a fault seen on a loaded machine)."""
    from continuum_wrench.daq.motion import plan_move

    assert session.backend is not None
    model = session.model
    last = session.backend.last_setpoints_m or session.backend.device.positions_m
    start = model.configuration(np.asarray(last, float))
    limits = session.backend.config.limits
    assert limits is not None
    fastest = plan_move(
        model, start, psi, limits.velocity_max_m_s, limits.acceleration_max_m_s2, None
    ).duration_s
    return max(MOVE_SLOWDOWN * fastest, plan.move_duration_s)


def run_palpation_sync(o: PalpationOptions) -> dict[str, Any]:
    """:func:`run_palpation` in a fresh event loop (the CLI)."""
    return asyncio.run(run_palpation(o))
