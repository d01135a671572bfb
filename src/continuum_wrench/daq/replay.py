"""Replay: re-run the live estimator on a recording's raw channels (drives no hardware).

For each cycle of the recording, ``/loadcell/raw`` counts -> forces with the calibration
(the file's ``calibration.toml`` attachment unless another is given; ``to_n`` exactly as
the live backend converted them, tare included) and ``/backbone/state`` positions (the
actuator displacements the loop used, paired with the raw sample by stamp) go through the
SAME :class:`~continuum_wrench.daq.pipeline.Estimator`. With the recorded calibration and
robot the replayed ``/wrench/estimate`` is bit-for-bit the recorded one (``bit_exact``
in the summary counts it).

Written to ``out``: ``/wrench/estimate``, ``/wrench/estimate/quality``,
``/robot/configuration``, ``/backbone/state`` (effort recomputed) and copies of
``/loadcell/raw``, ``/events`` and ``/sim/truth/wrench``.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.actuation.units import Calibration
from continuum_wrench.constants import G0
from continuum_wrench.daq.pipeline import Estimator, estimate_records, make_estimator
from continuum_wrench.daq.rig import load_calibration, load_robot
from continuum_wrench.daq.service import configuration_names
from continuum_wrench.errors import ConfigError, LogFormatError
from continuum_wrench.logging import (
    BackboneState,
    Event,
    LoadCellRaw,
    LoadCellTare,
    McapRecorder,
    RecordingInfo,
    SimTruthWrench,
    Sink,
    Tf,
    TfStatic,
    WrenchEstimate,
    open_recording,
)
from continuum_wrench.progress import Progress

__all__ = ["ReplayOptions", "replay"]

RAW = LoadCellRaw.topic
STATE = BackboneState.topic
ESTIMATE = WrenchEstimate.topic
#: recorded topics a replay writes out as they are
COPIED = (Event.topic, SimTruthWrench.topic, Tf.topic, TfStatic.topic)


@dataclass
class ReplayOptions:
    """``continuum-wrench replay`` arguments (``speed`` None = as fast as possible)."""

    input_path: Path
    calibration_path: Path | None = None
    config_path: Path | None = None
    out_path: Path | None = None
    view: bool = False
    save_view_path: Path | None = None
    speed: float | None = None
    progress: bool = True  # on stderr (continuum_wrench.progress); False: silent
    sinks: Sequence[Sink] = field(default_factory=tuple)  # extra sinks (called directly)
    #: apply a calibration fitted for another robot or board than the recording's
    force_calibration: bool = False
    #: where the recording holds the simulator's truth (/sim/truth/wrench): the replayed
    #: estimate's error against it (``truth`` in the summary; reading it costs time)
    truth_stats: bool = False
    #: "paper" or "twist"; None: the recording's run_params["estimator"], else "paper"
    estimator: str | None = None


@dataclass(frozen=True)
class _Board:
    board_id: int
    counts_per_n: float


def _recorded_board(params: Any) -> _Board | None:
    """The board a recording was made on (run parameter ``device_info``, written by ``run``
    and the experiments since the board reports it: ``daq.runner.board_params``), else
    None."""
    dev = params.get("device_info") if isinstance(params, dict) else None
    if not isinstance(dev, dict):
        return None
    bid, cpn = dev.get("board_id"), dev.get("counts_per_n")
    if isinstance(bid, int) and isinstance(cpn, int | float) and not isinstance(bid, bool):
        return _Board(bid, float(cpn))
    return None


def _toml(text: str, what: str, path: Path) -> dict[str, Any]:
    if not text.strip():
        raise LogFormatError(f"{path}: the recording carries no {what}; pass it explicitly")
    try:
        return schema.loads_toml(text, f"{path}: the recorded {what}")
    except ConfigError as exc:
        raise LogFormatError(str(exc)) from exc


def replay(o: ReplayOptions) -> dict[str, Any]:
    """Re-estimate a recording; returns a summary (counts, bit-exactness, speed)."""
    from continuum_wrench.estimation import RobotModel

    with open_recording(o.input_path, require=(RAW, STATE)) as rec:
        info = rec.info
        if o.config_path is not None:
            model, robot_text = load_robot(o.config_path)  # as the rig loads it
        else:
            robot_text = info.robot_config_toml
            data = _toml(robot_text, "robot config (robot.toml)", rec.path)
            try:
                model = RobotModel.from_dict(data, source=f"{rec.path} robot.toml")
            except ConfigError as exc:
                raise LogFormatError(f"{rec.path}: recorded robot.toml: {exc}") from exc
        n = model.n_segments
        if o.calibration_path is not None:
            cal, cal_text = load_calibration(o.calibration_path, n)
            # the recording's robot and board (its run parameters): another's is refused
            for line in cal.check_applies(
                model.digest(),
                _recorded_board(info.run_params),
                force=o.force_calibration,
                source=str(o.calibration_path),
            ):
                print(f"continuum-wrench: warning: {line}", file=sys.stderr)
        else:
            cal_text = info.calibration_toml
            data = _toml(cal_text, "calibration (calibration.toml)", rec.path)
            try:
                cal = Calibration.from_mapping(data, n)
            except ConfigError as exc:
                raise LogFormatError(f"{rec.path}: recorded calibration.toml: {exc}") from exc
        model = cal.apply_kinematics(model)  # [kinematics] corrections, as the live run did
        sinks: list[Sink] = list(o.sinks)
        progress = Progress("replay", unit="messages", quiet=not o.progress)
        with contextlib.ExitStack() as stack:  # every sink opened is closed, in any case
            stack.enter_context(progress)  # closed last: its last line after the sinks'
            for s in sinks:
                stack.callback(s.close)
            if o.out_path is not None:
                out = McapRecorder(
                    o.out_path,
                    metadata=RecordingInfo(
                        robot_config_toml=robot_text,
                        calibration_toml=cal_text,
                        run_params={**dict(info.run_params), "replay_of": str(o.input_path)},
                    ),
                )
                stack.callback(out.close)
                sinks.append(out)
            if o.view or o.save_view_path is not None:
                from continuum_wrench.logging import RerunSink

                view = (
                    RerunSink("save", o.save_view_path)
                    if o.save_view_path is not None
                    else RerunSink("serve")
                )
                stack.callback(view.close)
                sinks.append(view)
            kind = o.estimator or str((info.run_params or {}).get("estimator", "paper"))
            estimator = make_estimator(model, kind, cal)
            summary = _run(rec, model, cal, sinks, o.speed, progress, o.truth_stats, estimator)
            summary["estimator"] = kind
    summary["out"] = str(o.out_path) if o.out_path else None
    summary["calibration"] = str(o.calibration_path) if o.calibration_path else "recorded"
    summary["config"] = str(o.config_path) if o.config_path else "recorded"
    return summary


def _run(
    rec: Any,
    model: Any,
    cal: Calibration,
    sinks: Sequence[Sink],
    speed: float | None,
    progress: Progress,
    truth_stats: bool = False,
    estimator: Any = None,
) -> dict[str, Any]:
    estimator = Estimator(model) if estimator is None else estimator
    load_cells = cal.load_cells
    to_n = load_cells.to_n
    # tares the run made (/loadcell/tare): re-done on this calibration from the same mean
    # counts and expected forces (the live arithmetic: bit-exact with the recorded one),
    # each from the first sample after its stamp
    tares: deque[tuple[int, Any]] = deque()
    before_tare: Any = None  # the conversion before the last tare, while samples may need it
    # Stamps are not unique (the host stamps a burst of samples with one clock reading),
    # so raw samples and states are paired in order: a state goes with the oldest pending
    # raw sample of the same stamp, and a recorded estimate with the oldest replayed one.
    raws: deque[tuple[int, LoadCellRaw]] = deque()
    replayed: deque[tuple[int, tuple[float, ...]]] = deque()
    cfg_names = configuration_names(model.n_segments)
    samples = compared = exact = unpaired = forces_equal = 0
    max_diff = 0.0
    first_stamp: int | None = None
    last_stamp = 0
    t0 = time.monotonic()
    done = 0

    def publish(topic: str, stamp: int, record: Any) -> None:
        for s in sinks:
            s.publish(topic, stamp, record)

    # the copied topics only matter to a sink (decoding the truth alone is a quarter of a
    # bare replay's reading)
    truth_topic = SimTruthWrench.topic
    with_truth = truth_stats and rec.counts.get(truth_topic, 0) > 0
    copied = COPIED if sinks else (truth_topic,) if with_truth else ()
    wanted = (RAW, STATE, ESTIMATE, LoadCellTare.topic, *copied)
    last_est: tuple[int, tuple[float, ...]] | None = None
    errors: list[tuple[float, ...]] = []  # replayed estimate - truth, per sample
    progress.set_total(sum(rec.counts.get(t, 0) for t in wanted))
    for topic, stamp, record in rec.iter(topics=wanted):
        done += 1
        last_stamp = stamp
        if first_stamp is None:
            first_stamp = stamp
        if speed is not None:
            ahead = (stamp - first_stamp) * 1e-9 / speed - (time.monotonic() - t0)
            if ahead > 0.002:
                time.sleep(ahead)
        if topic == RAW:
            raws.append((stamp, record))
            publish(RAW, stamp, record)
        elif topic == ESTIMATE:
            while replayed and replayed[0][0] < stamp:
                replayed.popleft()
            if replayed and replayed[0][0] == stamp:
                mine = replayed.popleft()[1]
                theirs = (*record.force_n, *record.torque_nm)
                compared += 1
                if mine == tuple(theirs):
                    exact += 1
                else:
                    diff = np.abs(np.subtract(mine, theirs)).max()
                    max_diff = max(max_diff, float(diff))
        elif topic == LoadCellTare.topic:
            load_cells = load_cells.tared(record.mean_counts, record.expected_n)
            tares.append((stamp, load_cells.to_n))
            publish(
                topic,
                stamp,
                LoadCellTare(record.mean_counts, record.expected_n, list(load_cells.tare_n)),
            )
        elif topic == STATE:
            while tares and tares[0][0] < stamp:
                before_tare, to_n = to_n, tares.popleft()[1]
            while raws and raws[0][0] < stamp:
                raws.popleft()
                unpaired += 1
            if not raws or raws[0][0] != stamp:
                unpaired += 1
                continue
            raw = raws.popleft()[1]
            positions = np.asarray(record.position, dtype=np.float64)
            counts = np.asarray(raw.counts, dtype=np.int64)
            forces = to_n(counts)
            recorded = np.asarray(record.effort, dtype=np.float64)
            if before_tare is not None:
                # samples the live backend had converted before the tare took effect (queued
                # behind it) read as before it: known by the recorded forces, until the
                # first sample that reads as after it
                if np.array_equal(forces, recorded):
                    before_tare = None
                elif np.array_equal(old := before_tare(counts), recorded):
                    forces = old
            if np.array_equal(forces, recorded):
                forces_equal += 1
            est = estimator(positions, forces)
            samples += 1
            publish(STATE, stamp, BackboneState(list(record.name), positions, forces))
            for est_record in estimate_records(est, cfg_names):
                publish(est_record.topic, stamp, est_record)
            mine = (*est.force_n.tolist(), *est.torque_nm.tolist())
            replayed.append((stamp, mine))
            last_est = (stamp, mine)
        else:
            if topic == truth_topic and with_truth and last_est and last_est[0] == stamp:
                truth = (*record.force_n, *record.torque_nm)
                errors.append(tuple(a - b for a, b in zip(last_est[1], truth, strict=True)))
            if sinks:
                publish(topic, stamp, record)
        progress.update(done)
    elapsed = time.monotonic() - t0
    unpaired += len(raws)
    span = 0.0 if first_stamp is None else (last_stamp - first_stamp) * 1e-9
    return {
        "input": str(rec.path),
        "samples": samples,
        "unpaired": unpaired,
        "compared": compared,
        "bit_exact": exact,
        "max_abs_diff": max_diff,
        "forces_equal_recorded": forces_equal,
        "log_span_s": span,
        "elapsed_s": elapsed,
        "x_real_time": span / elapsed if elapsed > 0 else float("inf"),
        "truth": _truth_errors(errors) if with_truth else None,
    }


def _truth_errors(errors: list[tuple[float, ...]]) -> dict[str, Any] | None:
    """The replayed estimate's error against the simulator's truth over all compared
    samples: force (g) and moment (mN m) mean and std per axis, p95 and max of the norm."""
    if not errors:
        return None
    e = np.asarray(errors, dtype=np.float64)
    force_g, moment = e[:, :3] / (G0 * 1e-3), e[:, 3:] * 1e3

    def figures(x: np.ndarray) -> dict[str, Any]:
        norm = np.linalg.norm(x, axis=1)
        return {
            "mean": [float(v) for v in x.mean(axis=0)],  # per axis x, y, z
            "std": [float(v) for v in x.std(axis=0)],
            "p95": float(np.percentile(norm, 95)),  # of the error's norm
            "max": float(norm.max()),
        }

    return {"n": len(e), "force_err_g": figures(force_g), "moment_err_mNm": figures(moment)}
