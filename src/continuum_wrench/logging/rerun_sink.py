"""Rerun live view: force plots and the robot in 3D, decimated and sent in columns.

``RerunSink`` takes the same ``(topic, stamp_ns, record)`` stream as the MCAP recorder and
ignores topics it does not display. Time series are decimated to ``rate_hz`` (default 30 Hz)
in log time and sent with ``rr.send_columns`` every ``batch_s`` of log time, never one call
per 1 kHz sample; the robot shape and the wrench arrow are logged at ``shape_rate_hz``. Run
it behind a ``QueuedSink`` so that a slow or absent viewer never delays the service.

Modes (the SDK is warmed up in the constructor, before the loop starts):

- ``save``: write an .rrd file (``--save-view view.rrd``); open it with ``rerun view.rrd``.
- ``serve``: host a gRPC server bound to ``host`` (127.0.0.1 by default) on ``port``; a
  viewer attaches with ``rerun --connect rerun+http://127.0.0.1:9876/proxy``.
- ``connect``: stream to a viewer already running (``rerun``), default
  ``rerun+http://127.0.0.1:9876/proxy``.

Entities (the default blueprint lays them out): ``/force/components`` (Fx, Fy, Fz in g),
``/force/bound`` (+-eq. (22) force bound in g), ``/moment/components`` (mN m),
``/moment/bound``, ``/backbone/effort`` (the backbone forces, N), ``/quality/chi``,
``/force/truth`` (simulation, g), ``/events`` (text log), and in 3D ``/robot/backbones``
(centre lines), ``/robot/end_disk`` (frame axes) and ``/robot/wrench`` (force arrow at the tip).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench.errors import BadRecordError, InputError, require
from continuum_wrench.logging.topics import (
    RECORD_TYPES,
    BackboneState,
    EstimateQuality,
    Event,
    RobotShape,
    SimTruthWrench,
    TopicRecord,
    WrenchEstimate,
)

__all__ = [
    "DEFAULT_URL",
    "G0_M_S2",
    "N_TO_G",
    "VIEW_NICE",
    "VIEW_TOPICS",
    "RerunSink",
    "default_blueprint",
    "rerun_view_in_child",
]

#: Standard gravity, to show forces in grams-force as a bench user reads a weight.
G0_M_S2 = 9.80665
N_TO_G = 1000.0 / G0_M_S2
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
_MODES = ("save", "serve", "connect")
_LEVELS = {"debug": "DEBUG", "info": "INFO", "warn": "WARN", "error": "ERROR", "fatal": "CRITICAL"}


class _Series:
    """Decimated rows of one entity, waiting to be sent as columns."""

    def __init__(self, entity: str, width: int) -> None:
        self.entity = entity
        self.width = width
        self.times: list[float] = []
        self.rows: list[Sequence[float]] = []
        self.last_ns: int | None = None

    def offer(self, stamp_ns: int, period_ns: int, row: Sequence[float]) -> None:
        if self.last_ns is not None and stamp_ns - self.last_ns < period_ns:
            return
        self.last_ns = stamp_ns
        self.times.append(stamp_ns)
        self.rows.append(row)


class RerunSink:
    """A Sink that shows the estimate live in Rerun (see the module docstring)."""

    def __init__(
        self,
        mode: str = "save",
        path: str | Path | None = None,
        *,
        url: str | None = None,
        host: str = "127.0.0.1",
        port: int = 9876,
        rate_hz: float = 30.0,
        shape_rate_hz: float = 10.0,
        batch_s: float = 0.25,
        arrow_m_per_n: float = 0.2,
        application_id: str = "continuum_wrench",
        server_memory_limit: str = "512MiB",
    ) -> None:
        rr = require("rerun", "view")
        self._rr = rr
        if mode not in _MODES:
            raise InputError(f"RerunSink mode must be one of {_MODES}, got {mode!r}")
        if mode == "save" and path is None:
            raise InputError("RerunSink(mode='save') needs a path for the .rrd file")
        for name, value in (("rate_hz", rate_hz), ("shape_rate_hz", shape_rate_hz)):
            if not (math.isfinite(value) and 0 < value <= 1000):
                raise InputError(f"{name} must be in (0, 1000] Hz, got {value}")
        if not (math.isfinite(batch_s) and batch_s > 0):
            raise InputError(f"batch_s must be > 0, got {batch_s}")
        self.mode = mode
        self.path = Path(path) if path is not None else None
        self._period_ns = int(1e9 / rate_hz)
        self._last_in: dict[str, int] = {}
        self._shape_period_ns = int(1e9 / shape_rate_hz)
        self._batch_ns = int(batch_s * 1e9)
        self._arrow = float(arrow_m_per_n)
        self._t0: int | None = None
        self._last_send: int | None = None
        self._last_shape: int | None = None
        self._force_n = np.zeros(3)
        self._backbone_width: int | None = None
        self._closed = False
        self.columns_sent = 0
        self.rows_sent = 0
        self._series: dict[str, _Series] = {}

        rec = rr.RecordingStream(application_id, make_default=False)
        self._rec = rec
        blueprint = default_blueprint()
        if mode == "save":
            assert self.path is not None
            rec.save(self.path, default_blueprint=blueprint)
        elif mode == "serve":
            self.url = f"rerun+http://{host}:{port}/proxy"
            rec.set_sinks(
                rr.GrpcServerSink(bind_ip=host, port=port, server_memory_limit=server_memory_limit),
                default_blueprint=blueprint,
            )
        else:
            self.url = url or DEFAULT_URL
            rec.connect_grpc(self.url, default_blueprint=blueprint)
        self._warm_up()

    # -- Sink -------------------------------------------------------------------------------

    def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        """Take one record (the topic's record, or a mapping with its keys); topics the
        view does not show are ignored."""
        if self._closed:
            return
        shown = _HANDLERS.get(topic)
        if shown is None:
            return
        cls, handler = shown
        if topic in _SERIES_TOPICS:  # decimate before any work is done on the record
            last = self._last_in.get(topic)
            if last is not None and stamp_ns - last < self._period_ns:
                return
            self._last_in[topic] = stamp_ns
        if self._t0 is None:
            self._t0 = stamp_ns
            self._last_send = stamp_ns
        try:
            handler(self, stamp_ns, record if type(record) is cls else cls.coerce(record))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise BadRecordError(f"{topic} record cannot be shown: {exc!r}") from exc
        assert self._last_send is not None
        if stamp_ns - self._last_send >= self._batch_ns:
            self._send()
            self._last_send = stamp_ns

    def close(self) -> None:
        """Send what is buffered, flush and disconnect."""
        if self._closed:
            return
        self._closed = True
        self._send()
        self._rec.flush()
        self._rec.disconnect()

    def stats(self) -> dict[str, Any]:
        return {"columns_sent": self.columns_sent, "rows_sent": self.rows_sent}

    # -- internals --------------------------------------------------------------------------

    def _warm_up(self) -> None:
        rr, rec = self._rr, self._rec
        styles = {
            "/force/components": rr.SeriesLines(names=["Fx (g)", "Fy (g)", "Fz (g)"]),
            "/force/bound": rr.SeriesLines(
                names=["+bound (g)", "-bound (g)"], colors=[[160, 160, 160], [160, 160, 160]]
            ),
            "/moment/components": rr.SeriesLines(names=["Mx (mN m)", "My (mN m)", "Mz (mN m)"]),
            "/moment/bound": rr.SeriesLines(
                names=["+bound (mN m)", "-bound (mN m)"],
                colors=[[160, 160, 160], [160, 160, 160]],
            ),
            "/force/truth": rr.SeriesLines(names=["true Fx (g)", "true Fy (g)", "true Fz (g)"]),
            "/quality/chi": rr.SeriesLines(names=["chi"]),
        }
        for entity, style in styles.items():
            rec.log(entity, style, static=True)
        rec.log("/robot", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("/robot/base", rr.TransformAxes3D(0.02), static=True)
        rec.flush()

    def _time(self, stamp_ns: int) -> float:
        assert self._t0 is not None
        return (stamp_ns - self._t0) / 1e9

    def _offer(self, entity: str, stamp_ns: int, row: Sequence[float]) -> None:
        s = self._series.get(entity)
        if s is None:
            s = self._series[entity] = _Series(entity, len(row))
        elif len(row) != s.width:
            raise ValueError(f"{entity}: {len(row)} values, earlier rows had {s.width}")
        s.offer(stamp_ns, self._period_ns, row)

    def _send(self) -> None:
        rr, rec = self._rr, self._rec
        for s in self._series.values():
            if not s.rows:
                continue
            times = np.array([self._time(t) for t in s.times])
            values = np.asarray(s.rows, dtype=np.float64).reshape(len(s.rows), s.width)
            rec.send_columns(
                s.entity,
                indexes=[rr.TimeColumn("time", duration=times)],
                columns=rr.Scalars.columns(scalars=values),
            )
            self.columns_sent += 1
            self.rows_sent += len(s.rows)
            s.times.clear()
            s.rows.clear()

    def _on_wrench(self, stamp_ns: int, r: WrenchEstimate) -> None:
        f = [float(v) for v in r.force_n]
        m = [float(v) for v in r.torque_nm]
        if len(f) != 3 or len(m) != 3:
            raise ValueError("force_n and torque_nm need 3 values each")
        self._force_n = np.array(f)
        self._offer("/force/components", stamp_ns, [v * N_TO_G for v in f])
        self._offer("/moment/components", stamp_ns, [v * 1e3 for v in m])

    def _on_quality(self, stamp_ns: int, r: EstimateQuality) -> None:
        fb = float(r.force_bound_n) * N_TO_G
        mb = float(r.moment_bound_nm) * 1e3
        self._offer("/force/bound", stamp_ns, [fb, -fb])
        self._offer("/moment/bound", stamp_ns, [mb, -mb])
        self._offer("/quality/chi", stamp_ns, [float(r.chi)])

    def _on_backbone(self, stamp_ns: int, r: BackboneState) -> None:
        effort = [float(v) for v in r.effort]
        if self._backbone_width is None:
            self._backbone_width = len(effort)
            names = [str(n) + " (N)" for n in r.name] or None
            if names is not None and len(names) == len(effort):
                self._rec.log("/backbone/effort", self._rr.SeriesLines(names=names), static=True)
        self._offer("/backbone/effort", stamp_ns, effort)

    def _on_truth(self, stamp_ns: int, r: SimTruthWrench) -> None:
        f = [float(v) * N_TO_G for v in r.force_n]
        self._offer("/force/truth", stamp_ns, f)

    def _on_event(self, stamp_ns: int, r: Event) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time("time", duration=self._time(stamp_ns))
        level = _LEVELS.get(str(r.level), "INFO")
        rec.log(Event.topic, rr.TextLog(f"[{r.code}] {r.text}", level=level))

    def _on_shape(self, stamp_ns: int, r: RobotShape) -> None:
        if self._last_shape is not None and stamp_ns - self._last_shape < self._shape_period_ns:
            return
        self._last_shape = stamp_ns
        rr, rec = self._rr, self._rec
        pts = r.points
        try:
            arr: np.ndarray | None = np.asarray(pts, dtype=np.float64)
        except ValueError:  # polylines of different lengths
            arr = None
        if arr is not None and arr.ndim == 2:
            strips = [arr]
        elif arr is not None and arr.ndim == 3:
            strips = list(arr)
        else:
            strips = [np.asarray(p, dtype=np.float64) for p in pts]
        for s in strips:
            if s.ndim != 2 or s.shape[1] != 3:
                raise ValueError(f"points must be (N, 3) polylines, got shape {s.shape}")
        tip = strips[0][-1]
        rot = np.eye(3)
        frames = r.disk_frames
        if frames is not None and len(frames):
            last = np.asarray(frames[-1], dtype=np.float64)
            if last.shape != (4, 4):
                raise ValueError(f"disk_frames must be (K, 4, 4), got {last.shape}")
            tip, rot = last[:3, 3], last[:3, :3]
        elif r.disk_positions is not None and len(r.disk_positions):
            # what the service sends: the end disks' positions and rotations
            tip = np.asarray(r.disk_positions[-1], dtype=np.float64).reshape(3)
            if r.disk_rotations is not None and len(r.disk_rotations):
                rot = np.asarray(r.disk_rotations[-1], dtype=np.float64).reshape(3, 3)
        rec.set_time("time", duration=self._time(stamp_ns))
        rec.log("/robot/backbones", rr.LineStrips3D(strips, radii=0.0005))
        rec.log(
            "/robot/end_disk",
            rr.Transform3D(translation=tip, mat3x3=rot),
            rr.TransformAxes3D(0.01),
        )
        rec.log(
            "/robot/wrench",
            rr.Arrows3D(
                vectors=[self._force_n * self._arrow],
                origins=[tip],
                colors=[[230, 60, 60]],
                labels=[f"{np.linalg.norm(self._force_n) * N_TO_G:.1f} g"],
            ),
        )


#: topic -> (its record class, the handler its class names: ``view``)
_HANDLERS: dict[str, tuple[type[TopicRecord], Callable[..., None]]] = {
    t: (cls, getattr(RerunSink, f"_on_{cls.view.handler}"))
    for t, cls in RECORD_TYPES.items()
    if cls.view is not None
}

#: Topics shown as time series, decimated to ``rate_hz`` as they arrive.
_SERIES_TOPICS = frozenset(
    t for t, cls in RECORD_TYPES.items() if cls.view is not None and cls.view.series
)


#: The view's child runs at this niceness: a display is best effort, and on a small machine
#: it shares its CPU with the simulated board (``host.cpu``), which must not wait behind it.
VIEW_NICE = 10


def rerun_view_in_child(
    mode: str = "save",
    path: str | Path | None = None,
    rate_hz: float = 30.0,
    shape_rate_hz: float = 10.0,
    on_thread_start: Callable[[], None] | None = None,
    **kwargs: Any,
) -> Any:
    """A :class:`RerunSink` in a child process (``logging.process_sink``), as the service
    runs it: the SDK then never holds the loop's interpreter lock. Records are thinned
    to the view's own rates before they cross; ``.url`` and ``.path`` as on the sink."""
    from continuum_wrench.logging.process_sink import ChildProcessSink

    series = 1.0 / rate_hz
    sink = ChildProcessSink(
        f"{__name__}:RerunSink",
        {
            "mode": mode,
            "path": None if path is None else str(path),
            "rate_hz": rate_hz,
            "shape_rate_hz": shape_rate_hz,
            **kwargs,
        },
        topics=VIEW_TOPICS,
        min_period_s={
            **dict.fromkeys(_SERIES_TOPICS, series),
            RobotShape.topic: 1.0 / shape_rate_hz,
        },
        nice=VIEW_NICE,
        on_thread_start=on_thread_start,
    )
    sink.url = sink.info.get("url")  # type: ignore[attr-defined]
    return sink


#: Topics the live view shows; everything else is ignored.
VIEW_TOPICS: frozenset[str] = frozenset(_HANDLERS)


def default_blueprint() -> Any:
    """The default layout: 3D robot left; force, moment, backbone forces, chi right."""
    rrb = require("rerun.blueprint", "view")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/robot", name="robot and tip wrench"),
                rrb.TextLogView(origin=Event.topic, name="events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/force", name="tip force (g) with eq. (22) bound"),
                rrb.TimeSeriesView(origin="/moment", name="tip moment (mN m) with bound"),
                rrb.TimeSeriesView(origin="/backbone", name="backbone forces (N)"),
                rrb.TimeSeriesView(origin="/quality", name="performance index chi"),
            ),
            column_shares=[2, 3],
        ),
        # the timeline every series and the 3D view are logged on (the run's seconds)
        rrb.TimePanel(timeline="time"),
        collapse_panels=True,
    )
