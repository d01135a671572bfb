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

Two paths give the same summary and the same ``out`` file (a test compares them): at
``speed`` None with no sink but the ``out`` file, whole topics are read as columns
(``Recording.columns``), estimated in blocks (``Estimator.estimate_block``, the live
kernel: bit for bit the per-sample estimate) and written encoded in batches
(``encode_columns``, ``McapRecorder.write_encoded``); otherwise (paced replay, a live
view, extra sinks, ``by_record``) record by record, as the live loop publishes.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from operator import itemgetter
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
    TOPICS,
    BackboneState,
    EstimateQuality,
    Event,
    LoadCellRaw,
    LoadCellTare,
    McapRecorder,
    RecordingInfo,
    RobotConfiguration,
    SimTruthWrench,
    Sink,
    Tf,
    TfStatic,
    WrenchEstimate,
    open_recording,
)
from continuum_wrench.logging.cdr_generic import record_encoder
from continuum_wrench.logging.columns import NotColumnarError, TopicColumns, encode_columns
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
    #: decode and estimate record by record (the reference path; the default reads whole
    #: topics as columns when it can: ``speed`` None and no sink but the ``--out`` file)
    by_record: bool = False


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
            args = (rec, model, cal, sinks, o.speed, progress, o.truth_stats, estimator)
            summary = None
            columns = not o.by_record and o.speed is None
            if columns and all(isinstance(s, McapRecorder) for s in sinks):
                try:
                    summary = _run_columns(*args)
                except NotColumnarError:
                    summary = None  # a recording whose topics change shape: record by record
            if summary is None:
                summary = _run(*args)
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
    truth = _truth_errors(errors) if with_truth else None
    counts = (samples, unpaired, compared, exact)
    return _summary(rec, counts, max_diff, forces_equal, span, elapsed, truth)


#: samples estimated at once by the column path (bounds its memory: ~1 kB a sample)
BLOCK = 8192


def _pair(
    a_order: np.ndarray, a_stamp: np.ndarray, b_order: np.ndarray, b_stamp: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Pair each b with the oldest pending a of the same stamp, as the record path's deque
    does (an a is pending from its place in the file on; b pops the older stamps): the
    indexes (into a, into b) of the pairs and how many a and b stayed unpaired."""
    na, nb = len(a_order), len(b_order)
    if (
        na == nb
        and np.array_equal(a_stamp, b_stamp)
        and bool(np.all(a_order < b_order))
        and bool(np.all(a_order[1:] > b_order[:-1]))
    ):  # each b right after its a: the common case, no loop
        idx = np.arange(na)
        return idx, idx, 0
    ia: list[int] = []
    ib: list[int] = []
    unpaired = 0
    i = 0
    ao, ast = a_order.tolist(), a_stamp.tolist()
    for j, (o, st) in enumerate(zip(b_order.tolist(), b_stamp.tolist(), strict=True)):
        while i < na and ao[i] < o and ast[i] < st:
            i += 1
            unpaired += 1
        if i < na and ao[i] < o and ast[i] == st:
            ia.append(i)
            ib.append(j)
            i += 1
        else:
            unpaired += 1
    unpaired += na - i
    return np.array(ia, dtype=np.intp), np.array(ib, dtype=np.intp), unpaired


def _estimate_columns(
    estimator: Any, positions: np.ndarray, forces: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The wrench (m, 6) and the quality and psi columns of every sample: the paper
    estimator in blocks (``Estimator.estimate_block``, bit for bit its per-sample call),
    any other (twist) sample by sample."""
    m = len(positions)
    w = np.empty((m, 6))
    valid = np.empty(m, dtype=bool)
    quality = np.empty((m, 4))
    psi: np.ndarray | None = None
    if isinstance(estimator, Estimator):
        for lo in range(0, m, BLOCK):
            hi = min(m, lo + BLOCK)
            b = estimator.estimate_block(positions[lo:hi], forces[lo:hi])
            w[lo:hi, :3], w[lo:hi, 3:] = b.force_n, b.torque_nm
            per = b.configs
            p = np.array([c[0] for c in per])
            if psi is None:
                psi = np.empty((m, p.shape[1]))
            psi[lo:hi] = p[b.config_index]
            valid[lo:hi] = np.array([c[1] for c in per], dtype=bool)[b.config_index]
            quality[lo:hi] = np.array([c[2:6] for c in per], dtype=np.float64)[b.config_index]
    else:
        for k in range(m):
            e = estimator(positions[k], forces[k])
            if psi is None:
                psi = np.empty((m, len(e.psi)))
            w[k, :3], w[k, 3:], psi[k] = e.force_n, e.torque_nm, e.psi
            valid[k] = e.valid
            quality[k] = (e.condition, e.force_bound_n, e.moment_bound_nm, e.chi)
    cols = {
        "psi_rad": psi if psi is not None else np.empty((0, 0)),
        "valid": valid,
        "condition": quality[:, 0],
        "force_bound_n": quality[:, 1],
        "moment_bound_nm": quality[:, 2],
        "chi": quality[:, 3],
    }
    return w, cols


def _run_columns(
    rec: Any,
    model: Any,
    cal: Calibration,
    sinks: Sequence[Sink],
    speed: float | None,
    progress: Progress,
    truth_stats: bool = False,
    estimator: Any = None,
) -> dict[str, Any]:
    """:func:`_run` over columns (``Recording.columns``): the same pairing, tares,
    estimates, comparison and output, whole topics at a time. Only for ``speed`` None
    and sinks that are ``McapRecorder`` (the ``--out`` file, written with
    ``write_encoded``)."""
    estimator = Estimator(model) if estimator is None else estimator
    outs = [s for s in sinks if isinstance(s, McapRecorder)]
    truth_topic = SimTruthWrench.topic
    tare_topic = LoadCellTare.topic
    with_truth = truth_stats and rec.counts.get(truth_topic, 0) > 0
    copied = COPIED if sinks else (truth_topic,) if with_truth else ()
    wanted = (RAW, STATE, ESTIMATE, tare_topic, *copied)
    progress.set_total(sum(rec.counts.get(t, 0) for t in wanted))
    t0 = time.monotonic()
    cols = rec.columns(wanted)
    raw, state, recorded = cols[RAW], cols[STATE], cols[ESTIMATE]
    tares = cols[tare_topic]
    # the span: the first and the last message read, in file order
    orders = [c.order for c in cols.values() if len(c)]
    stamps = [c.log_time_ns for c in cols.values() if len(c)]
    if orders:
        first = min(range(len(orders)), key=lambda k: orders[k][0])
        last = max(range(len(orders)), key=lambda k: orders[k][-1])
        span = (int(stamps[last][-1]) - int(stamps[first][0])) * 1e-9
    else:
        span = 0.0
    ir, js, unpaired = _pair(raw.order, raw.log_time_ns, state.order, state.log_time_ns)
    st_order, st_stamp = state.order[js], state.log_time_ns[js]
    counts = raw.values["counts"][ir]
    positions = state.values["position"][js]
    recorded_forces = state.values["effort"][js]
    # tares: each applies to the states after its stamp (popped at a state, in file order,
    # as the record path's deque); conversions[k] after the k-th
    load_cells = cal.load_cells
    conversions = [load_cells.to_n]
    tare_out: list[LoadCellTare] = []
    for r in tares.records or []:
        load_cells = load_cells.tared(r.mean_counts, r.expected_n)
        conversions.append(load_cells.to_n)
        tare_out.append(LoadCellTare(r.mean_counts, r.expected_n, list(load_cells.tare_n)))
    conv = np.zeros(len(js), dtype=np.intp)
    windows: list[tuple[int, int]] = []  # (first paired sample after a pop, conversion)
    if tare_out:
        t_order, t_stamp = tares.order.tolist(), tares.log_time_ns.tolist()
        all_order, all_stamp = state.order.tolist(), state.log_time_ns.tolist()
        paired_at = np.full(len(state), -1, dtype=np.intp)
        paired_at[js] = np.arange(len(js))
        ti = 0
        nxt = 0  # the next paired sample
        for j in range(len(state)):
            popped = False
            while ti < len(t_order) and t_order[ti] < all_order[j] and t_stamp[ti] < all_stamp[j]:
                ti += 1
                popped = True
            if popped:
                windows.append((nxt, ti))
            if paired_at[j] >= 0:
                conv[paired_at[j]] = ti
                nxt = paired_at[j] + 1
        windows = [(p, k) for p, k in windows if p < len(js)]
    forces = np.empty(recorded_forces.shape)
    for k in np.unique(conv).tolist():
        sel = conv == k
        forces[sel] = conversions[k](counts[sel])
    for w_i, (p0, k) in enumerate(windows):
        # samples converted before the tare took effect read as before it, until the first
        # that reads as after it (the record path's ``before_tare``)
        p1 = windows[w_i + 1][0] if w_i + 1 < len(windows) else len(js)
        new_eq = np.all(forces[p0:p1] == recorded_forces[p0:p1], axis=1)
        stop = p0 + (int(np.argmax(new_eq)) if new_eq.any() else p1 - p0)
        if stop > p0:
            old = conversions[k - 1](counts[p0:stop])
            old_eq = np.all(old == recorded_forces[p0:stop], axis=1)
            forces[p0:stop][old_eq] = old[old_eq]
    forces_equal = int(np.count_nonzero(np.all(forces == recorded_forces, axis=1)))
    w, quality = _estimate_columns(estimator, positions, forces)
    samples = len(js)
    # the recorded estimates, each with the oldest replayed one of its stamp
    ie, ke, _ = _pair(st_order, st_stamp, recorded.order, recorded.log_time_ns)
    if len(recorded):
        theirs = np.concatenate(
            [recorded.values["force_n"][ke], recorded.values["torque_nm"][ke]], axis=1
        )
    else:  # a recording without estimates: nothing to compare
        theirs = np.zeros((0, 6))
    mine = w[ie]
    same = np.all(mine == theirs, axis=1)
    exact = int(np.count_nonzero(same))
    compared = len(ie)
    max_diff = float(np.abs(mine[~same] - theirs[~same]).max()) if exact < compared else 0.0
    truth = None
    if with_truth:
        tc = cols[truth_topic]
        at = np.searchsorted(st_order, tc.order) - 1  # the last replayed estimate before it
        ok = at >= 0
        ok[ok] = st_stamp[at[ok]] == tc.log_time_ns[ok]
        true_w = np.concatenate([tc.values["force_n"], tc.values["torque_nm"]], axis=1)
        errors = w[at[ok]] - true_w[ok]
        truth = _truth_errors([tuple(e) for e in errors.tolist()])
    if outs:
        # BLOCK replayed samples (and what lies between them in the file) at a time
        edges = [-1, *st_order[BLOCK::BLOCK].tolist(), np.iinfo(np.int64).max]
        copies = {t: cols[t] for t in copied}
        for lo, hi in pairwise(edges):
            messages = _encoded_output(
                model,
                raw,
                state,
                st_stamp,
                st_order,
                positions,
                forces,
                w,
                quality,
                tares,
                tare_out,
                copies,
                (lo, hi),
            )
            for out in outs:
                out.write_encoded(messages)
    progress.update(sum(len(c) for c in cols.values()))
    elapsed = time.monotonic() - t0
    counts = (samples, unpaired, compared, exact)
    return _summary(rec, counts, max_diff, forces_equal, span, elapsed, truth)


def _summary(
    rec: Any,
    counts: tuple[int, int, int, int],
    max_diff: Any,
    forces_equal: Any,
    span: float,
    elapsed: float,
    truth: dict[str, Any] | None,
) -> dict[str, Any]:
    """One log's replay summary (the keys of ``replay --json`` and the jobs table), from
    either path: ``counts`` = (samples, unpaired, compared, bit-exact)."""
    samples, unpaired, compared, exact = counts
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
        "truth": truth,
    }


def _encoded_output(
    model: Any,
    raw: TopicColumns,
    state: TopicColumns,
    st_stamp: np.ndarray,
    st_order: np.ndarray,
    positions: np.ndarray,
    forces: np.ndarray,
    w: np.ndarray,
    quality: dict[str, np.ndarray],
    tares: TopicColumns,
    tare_out: list[LoadCellTare],
    copied: dict[str, TopicColumns],
    span: tuple[int, int],
) -> list[tuple[str, int, bytes]]:
    """What the record path publishes to ``--out`` for the recorded messages whose file
    order is in ``span`` [lo, hi), encoded, in its order: each raw sample and copied
    message where it was in the file, each replayed sample's state, configuration,
    estimate and quality where its recorded state was."""
    lo, hi = span

    def part(order: np.ndarray) -> slice:
        a, b = np.searchsorted(order, (lo, hi))
        return slice(int(a), int(b))

    keys: list[np.ndarray] = []
    topics: list[str] = []
    stamp_parts: list[np.ndarray] = []
    all_data: list[bytes] = []

    def add(topic: str, order: np.ndarray, sub: int, stamps: np.ndarray, encoded: list[bytes]):
        keys.append(order * 8 + sub)
        topics.append(topic)
        stamp_parts.append(np.asarray(stamps, dtype=np.int64))
        all_data.extend(encoded)

    r = part(raw.order)
    add(
        RAW,
        raw.order[r],
        0,
        raw.log_time_ns[r],
        encode_columns(LoadCellRaw, raw.log_time_ns[r], {k: v[r] for k, v in raw.values.items()}),
    )
    p = part(st_order)
    order, stamps = st_order[p], st_stamp[p]
    per_state = (
        (BackboneState, {"position": positions[p], "effort": forces[p]}, state.names or []),
        (
            RobotConfiguration,
            {"psi_rad": quality["psi_rad"][p]},
            configuration_names(model.n_segments),
        ),
        (WrenchEstimate, {"force_n": w[p, :3], "torque_nm": w[p, 3:]}, None),
        (EstimateQuality, {k: quality[k][p] for k in EstimateQuality.cdr_columns}, None),
    )
    for sub, (cls, values, names) in enumerate(per_state, start=1):
        add(cls.topic, order, sub, stamps, encode_columns(cls, stamps, values, names))
    if tare_out:
        encode = record_encoder(LoadCellTare)
        t = part(tares.order)
        add(
            LoadCellTare.topic,
            tares.order[t],
            0,
            tares.log_time_ns[t],
            [
                encode(stamp, rec)
                for stamp, rec in zip(tares.log_time_ns[t].tolist(), tare_out[t], strict=True)
            ],
        )
    for topic, c in copied.items():
        k = part(c.order)
        if k.start == k.stop:
            continue
        cls = TOPICS[topic]
        at = c.log_time_ns[k]
        if c.records is not None:
            encode = record_encoder(cls)
            data = [
                encode(stamp, cls.coerce(rec))
                for stamp, rec in zip(at.tolist(), c.records[k], strict=True)
            ]
        else:
            data = encode_columns(cls, at, {f: v[k] for f, v in c.values.items()}, c.names)
        add(topic, c.order[k], 0, at, data)
    if not all_data:
        return []
    perm = np.argsort(np.concatenate(keys), kind="stable")
    which = np.repeat(np.arange(len(keys)), [len(k) for k in keys])[perm]
    names_ = itemgetter(*which.tolist())(topics) if len(perm) > 1 else (topics[which[0]],)
    stamps_ = np.concatenate(stamp_parts)[perm].tolist()
    ordered = itemgetter(*perm.tolist())(all_data) if len(perm) > 1 else (all_data[perm[0]],)
    return list(zip(names_, stamps_, ordered, strict=True))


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
