"""The one table of topics: a typed, frozen record class per topic, carrying its spec.

Every topic the service publishes is one class here (``WrenchEstimate``, ``LoadCellRaw``,
...). The class is the topic's only definition: as class data it carries the topic name
(``WrenchEstimate.topic``), the ROS 2 message type that carries it in an MCAP file
(standard types where they exist, self-describing ``continuum_wrench_msgs`` definitions
otherwise) with its message definition, how a record becomes that message (``message``,
validating) and how a decoded message becomes the record again (``from_message``), the
hand-written CDR codec for it (``cdr_encode``, ``cdr_fields``) and what the live view does
with it (``view``). Everybody else (the service, the recorder, the reader, replay, the view,
the experiment session) looks topics up in :data:`RECORD_TYPES` / :data:`TOPICS`, built by
:func:`table` from those classes.

A record is an instance: fields with units in their names, read as attributes
(``r.force_n``) or, as a read-only mapping, by key (``r["force_n"]``). Sinks receive
``publish(topic, stamp_ns, record)``; a plain mapping with the same keys is accepted
wherever a record is (``coerce``). The header stamp of a message is always the
``stamp_ns`` it was published with, so records carry no time of their own.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, fields
from types import MappingProxyType
from typing import Any, ClassVar, TypeAlias, TypeVar

import numpy as np

from continuum_wrench.errors import BadRecordError, UnknownTopicError
from continuum_wrench.logging import _cdr_fast as cdr

__all__ = [
    "ARROW_M_PER_N",
    "CAN_FRAME_MSGDEF",
    "CYCLE_TIMING_MSGDEF",
    "DISPLAY_TOPICS",
    "ESTIMATE_QUALITY_MSGDEF",
    "JOINT_STATE_MSGDEF",
    "LOADCELL_RAW_MSGDEF",
    "LOADCELL_TARE_MSGDEF",
    "LOG_LEVELS",
    "LOG_MSGDEF",
    "MARKER_ARRAY_MSGDEF",
    "POSE_STAMPED_MSGDEF",
    "RECORD_TYPES",
    "REPLAY_TOPICS",
    "TELEOP_COUNTERS",
    "TELEOP_STATUS_MSGDEF",
    "TF_MESSAGE_MSGDEF",
    "TOPICS",
    "WRENCH_FRAME_ID",
    "WRENCH_STAMPED_MSGDEF",
    "BackboneState",
    "CanRx",
    "CanTx",
    "CycleTiming",
    "EstimateQuality",
    "Event",
    "LoadCellRaw",
    "LoadCellTare",
    "RobotConfiguration",
    "RobotMarkers",
    "RobotShape",
    "SimTruthWrench",
    "TeleopFeedback",
    "TeleopStatus",
    "TeleopTarget",
    "TeleopTip",
    "Tf",
    "TfStatic",
    "TopicRecord",
    "TopicSpec",
    "Transform",
    "View",
    "WrenchEstimate",
    "check_record",
    "quaternion_xyzw_to_rotation",
    "rotation_to_quaternion_xyzw",
    "spec",
    "table",
]

#: a vector field: a sequence of numbers or a 1-D numpy array
Vector: TypeAlias = "Sequence[float] | np.ndarray"

_SEP = "=" * 80

_TIME = """MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""

_HEADER = """MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id"""

_VECTOR3 = """MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z"""

_WRENCH = """MSG: geometry_msgs/Wrench
Vector3 force
Vector3 torque"""


def _msgdef(main: str, *deps: str) -> str:
    """A ROS 2 ``.msg`` text with its dependencies, the way ros2 bag embeds them."""
    parts = [main.strip()]
    for dep in deps:
        parts.append(_SEP)
        parts.append(dep.strip())
    return "\n".join(parts) + "\n"


WRENCH_STAMPED_MSGDEF = _msgdef(
    """std_msgs/Header header
geometry_msgs/Wrench wrench""",
    _HEADER,
    _TIME,
    _WRENCH,
    _VECTOR3,
)

JOINT_STATE_MSGDEF = _msgdef(
    """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort""",
    _HEADER,
    _TIME,
)

LOG_MSGDEF = _msgdef(
    """byte DEBUG=10
byte INFO=20
byte WARN=30
byte ERROR=40
byte FATAL=50
builtin_interfaces/Time stamp
uint8 level
string name
string msg
string file
string function
uint32 line""",
    _TIME,
)

ESTIMATE_QUALITY_MSGDEF = _msgdef(
    """# Quality of one wrench estimate (Xu & Simaan 2010).
# valid: the estimator produced a usable wrench (not near-singular)
# condition: condition number of the stacked static Jacobian used by the estimate
# force_bound_n: eq. (22) bound on the force error, N
# moment_bound_nm: eq. (22) bound on the moment error, N m
# chi: performance index, eq. (23)
std_msgs/Header header
bool valid
float64 condition
float64 force_bound_n
float64 moment_bound_nm
float64 chi""",
    _HEADER,
    _TIME,
)

LOADCELL_RAW_MSGDEF = _msgdef(
    """# Raw load-cell board sample: ADC counts per channel and status flags per channel.
std_msgs/Header header
uint32 seq
uint16[] counts
uint8[] status""",
    _HEADER,
    _TIME,
)

CYCLE_TIMING_MSGDEF = _msgdef(
    """# Timing of one acquisition cycle (monotonic clock, ns).
# arrival_ns: when the sample arrived; published_ns: when its estimate was published.
int64 arrival_ns
int64 published_ns
uint32 seq""",
)

POSE_STAMPED_MSGDEF = _msgdef(
    """std_msgs/Header header
geometry_msgs/Pose pose""",
    _HEADER,
    _TIME,
    """MSG: geometry_msgs/Pose
Point position
Quaternion orientation""",
    """MSG: geometry_msgs/Point
float64 x
float64 y
float64 z""",
    """MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w""",
)

#: Event level names and their rcl_interfaces/msg/Log numbers.
LOG_LEVELS: dict[str, int] = {"debug": 10, "info": 20, "warn": 30, "error": 40, "fatal": 50}
_LEVEL_NAMES = {v: k for k, v in LOG_LEVELS.items()}


#: the frame of the stamped messages (but the wrenches'): the robot's base
FRAME_ID = "base"
#: the frame of the estimated and the true tip wrench: its origin is the moment point (the
#: last end disk's centre), its axes the base's (ROS takes a wrench's moment about the
#: origin of its frame); /tf carries base -> this frame
WRENCH_FRAME_ID = "wrench_point"


def _sec_nsec(stamp_ns: int) -> tuple[int, int]:
    """A ROS 2 Time's (sec, nanosec) of ``stamp_ns`` (BadRecordError past int32 seconds)."""
    sec, nsec = divmod(stamp_ns if type(stamp_ns) is int else int(stamp_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise BadRecordError(f"stamp_ns {stamp_ns} does not fit a ROS 2 Time (int32 seconds)")
    return sec, nsec


def _stamp(stamp_ns: int) -> dict[str, int]:
    sec, nsec = _sec_nsec(stamp_ns)
    return {"sec": sec, "nanosec": nsec}


def _header(stamp_ns: int, frame_id: str = FRAME_ID) -> dict[str, Any]:
    return {"stamp": _stamp(stamp_ns), "frame_id": frame_id}


def _as_list(value: Any, kinds: str, convert: Callable[[Any], Any], what: str) -> list[Any]:
    """``value`` as a list of Python numbers: a 1-D numpy array of one of these dtype kinds
    through its ``tolist`` (the same numbers as converting each element, at a fraction of
    the cost), anything else element by element (ValueError / TypeError: ``what``)."""
    dtype = getattr(value, "dtype", None)
    if dtype is not None and dtype.kind in kinds and getattr(value, "ndim", None) == 1:
        out: list[Any] = value.tolist()
        return out
    try:
        return [convert(v) for v in value]
    except (TypeError, ValueError):
        raise ValueError(what) from None


def _floats(value: Any, topic: str, key: str, length: int | None = None) -> list[float]:
    if type(value) is np.ndarray and value.ndim == 1 and value.dtype.kind == "f":
        out: list[float] = value.tolist()  # what the service publishes: no second look
    else:
        try:
            out = _as_list(value, "f", float, "numbers")
        except ValueError as exc:
            raise BadRecordError(f"{topic}.{key} must be a sequence of {exc}") from None
    if length is not None and len(out) != length:
        raise BadRecordError(f"{topic}.{key} must have {length} values, got {len(out)}")
    return out


#: the range of values an integer dtype holds
_INT_RANGE: dict[Any, tuple[int, int]] = {}


def _ints(value: Any, topic: str, key: str, lo: int, hi: int) -> list[int]:
    try:
        out = _as_list(value, "iu", int, "integers")
    except ValueError as exc:
        raise BadRecordError(f"{topic}.{key} must be a sequence of {exc}") from None
    dtype = getattr(value, "dtype", None)
    if dtype is not None:
        held = _INT_RANGE.get(dtype)
        if held is None and dtype.kind in "iu":
            info = np.iinfo(dtype)
            held = _INT_RANGE[dtype] = (int(info.min), int(info.max))
        if held is not None and lo <= held[0] and held[1] <= hi:
            return out  # the dtype holds nothing out of range (uint8 status)
    if out and not (lo <= min(out) and max(out) <= hi):
        v = next(v for v in out if not lo <= v <= hi)
        raise BadRecordError(f"{topic}.{key} value {v} outside [{lo}, {hi}]")
    return out


def _int(value: Any, topic: str, key: str, lo: int, hi: int) -> int:
    if type(value) is int and lo <= value <= hi:
        return value
    if isinstance(value, bool):
        raise BadRecordError(f"{topic}.{key} must be an integer, got {value!r}")
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise BadRecordError(f"{topic}.{key} must be an integer, got {value!r}") from None
    if v != value or not lo <= v <= hi:
        raise BadRecordError(f"{topic}.{key} = {value!r} is not an integer in [{lo}, {hi}]")
    return v


def _float(value: Any, topic: str, key: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise BadRecordError(f"{topic}.{key} must be a number, got {value!r}") from None


def _xyz(v: Sequence[float]) -> dict[str, float]:
    """A geometry_msgs Vector3 / Point dict (the first three values)."""
    return {"x": v[0], "y": v[1], "z": v[2]}


def _vector(m: Any) -> list[float]:
    """The x, y, z of a decoded Vector3 / Point (or a quaternion's vector part)."""
    return [m.x, m.y, m.z]


#: the name lists checked before (the service publishes the same few every cycle)
_CHECKED_NAMES: set[tuple[str, ...]] = set()


def _strings(value: Any, topic: str, key: str) -> tuple[str, ...]:
    if isinstance(value, str):
        raise BadRecordError(f"{topic}.{key} must be a list of strings")
    try:
        names = tuple(value)
        if names in _CHECKED_NAMES:  # checked before: no second look at each
            return names
    except TypeError:
        raise BadRecordError(f"{topic}.{key} must be a list of strings") from None
    if not all(isinstance(v, str) for v in names):
        raise BadRecordError(f"{topic}.{key} must be a list of strings")
    if len(_CHECKED_NAMES) >= 64:
        _CHECKED_NAMES.clear()
    _CHECKED_NAMES.add(names)
    return names


_I64 = (-(2**63), 2**63 - 1)
_U64 = (0, 2**64 - 1)
_U32 = (0, 0xFFFFFFFF)

R = TypeVar("R", bound="TopicRecord")

ESTIMATE_QUALITY_FIELDS = ("valid", "condition", "force_bound_n", "moment_bound_nm", "chi")


def _columns(*same: str, **renamed: str) -> Mapping[str, str]:
    """A topic class's ``cdr_columns``: layout regions named as the record's fields
    (``same``) or as another field (``renamed``: region=field), read-only."""
    return MappingProxyType({**{k: k for k in same}, **renamed})


@dataclass(frozen=True, slots=True)
class View:
    """How the live view shows a topic: its handler (``RerunSink._on_<handler>``), and
    whether as time series, decimated to the view's rate as the records arrive."""

    handler: str
    series: bool = False


class TopicRecord(Mapping[str, Any]):
    """Base of the topic records: the topic's spec as class data, the fields as slots.

    Subclasses are frozen ``slots`` dataclasses; :func:`table` fills in ``record_keys``
    (the field names, which are the record's keys). ``message`` / ``from_message`` are
    the record <-> ROS 2 message dict codec, ``cdr_encode`` the hand-written encoder of
    that dict for ``msgdef``, ``cdr_pack`` the same bytes straight from a record (what the
    recorder uses) and ``cdr_fields`` the hand-written decoder of its bytes to
    the field values (None: the generic mcap_ros2 codec is used).
    """

    __slots__ = ()

    topic: ClassVar[str]
    schema_name: ClassVar[str] = ""
    msgdef: ClassVar[str] = ""
    #: what the topic carries (the first paragraph of the class docstring)
    doc: ClassVar[str] = ""
    #: False for display-only topics (live views use them, recorders skip them)
    recorded: ClassVar[bool] = True
    #: True for a latched topic (QoS transient_local: a late subscriber gets the last one)
    latched: ClassVar[bool] = False
    #: what the live view does with it (None: not shown)
    view: ClassVar[View | None] = None
    record_keys: ClassVar[tuple[str, ...]] = ()
    cdr_encode: ClassVar[Callable[[dict[str, Any]], bytes] | None] = None
    cdr_fields: ClassVar[Callable[[bytes], tuple[Any, ...]] | None] = None
    #: ``cdr_pack(stamp_ns, record) -> bytes``: validated as ``message``, then packed with
    #: the bytes ``cdr_encode(message(stamp_ns, record))`` gives (a classmethod), or None
    cdr_pack: ClassVar[Callable[[int, Any], bytes] | None] = None
    #: ``cdr_layout(data) -> regions``: where one message's values sit (``_cdr_fast``'s
    #: ``*_layout``), for decoding a topic's messages as columns (logging.columns); with
    #: ``cdr_columns``, the record field of each region (regions not named are skipped)
    cdr_layout: ClassVar[Callable[[bytes], list[Any]] | None] = None
    cdr_columns: ClassVar[Mapping[str, str]] = MappingProxyType({})
    _keyset: ClassVar[frozenset[str]] = frozenset()
    _required: ClassVar[frozenset[str]] = frozenset()

    # -- read-only mapping view (``record["force_n"]``) ----------------------------------
    def __getitem__(self, key: str) -> Any:
        if key in self._keyset:
            return getattr(self, key)
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return iter(self.record_keys)

    def __len__(self) -> int:
        return len(self.record_keys)

    # -- codec ----------------------------------------------------------------------------
    @classmethod
    def coerce(cls: type[R], record: Any) -> R:
        """``record`` as this class: itself, or built from a mapping with the same keys
        (BadRecordError names a missing key or a record that is no mapping)."""
        if isinstance(record, cls):
            return record
        topic = cls.topic
        if not isinstance(record, Mapping):
            raise BadRecordError(
                f"record for {topic} must be a mapping, got {type(record).__name__}"
            )
        values = {}
        for k in cls.record_keys:
            if k in record:
                values[k] = record[k]
            elif k in cls._required:
                raise BadRecordError(f"record for {topic} lacks key {k!r}")
        return cls(**values)

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        """The ROS 2 message dict of record ``r`` (validated: BadRecordError)."""
        raise NotImplementedError(f"{cls.__name__} is not recorded")

    @classmethod
    def from_message(cls: type[R], m: Any) -> R:
        """The record of a message decoded by the generic (mcap_ros2) decoder."""
        raise NotImplementedError(f"{cls.__name__} is not recorded")


@dataclass(frozen=True, slots=True, eq=False)
class _Wrench(TopicRecord):
    """A wrench, N and N m (geometry_msgs/msg/WrenchStamped in ``frame_id``)."""

    force_n: Vector
    torque_nm: Vector

    #: the message's frame: its origin is the point the moment is taken about
    frame_id: ClassVar[str] = WRENCH_FRAME_ID

    schema_name = "geometry_msgs/msg/WrenchStamped"
    msgdef = WRENCH_STAMPED_MSGDEF
    cdr_encode = staticmethod(cdr.encode_wrench_stamped)
    cdr_fields = staticmethod(cdr.wrench_stamped)
    cdr_layout = staticmethod(cdr.wrench_stamped_layout)
    cdr_columns = _columns(force="force_n", torque="torque_nm")

    @classmethod
    def _checked(cls, r: Any) -> tuple[list[float], list[float]]:
        topic = cls.topic
        return _floats(r.force_n, topic, "force_n", 3), _floats(r.torque_nm, topic, "torque_nm", 3)

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        f, t = cls._checked(r)
        wrench = {"force": _xyz(f), "torque": _xyz(t)}
        return {"header": _header(stamp_ns, cls.frame_id), "wrench": wrench}

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        f, t = cls._checked(r)
        return cdr.pack_wrench_stamped(*_sec_nsec(stamp_ns), cls.frame_id, f, t)

    @classmethod
    def from_message(cls: type[R], m: Any) -> R:
        w = m.wrench
        return cls(_vector(w.force), _vector(w.torque))  # type: ignore[call-arg]


@dataclass(frozen=True, slots=True, eq=False)
class WrenchEstimate(_Wrench):
    """The estimated tip wrench, N and N m, in frame ``wrench_point`` (base axes, origin at
    the last end disk's centre, the moment point of eqs. 16/17)."""

    topic = "/wrench/estimate"
    view = View("wrench", series=True)


@dataclass(frozen=True, slots=True, eq=False)
class SimTruthWrench(_Wrench):
    """Simulation only: the plant's true tip wrench, N and N m, in frame ``wrench_point``."""

    topic = "/sim/truth/wrench"
    view = View("truth", series=True)


@dataclass(frozen=True, slots=True, eq=False)
class TeleopFeedback(_Wrench):
    """Teleoperation: the force feedback sent to the master (master frame), N and N m."""

    topic = "/teleop/feedback"
    frame_id = "master"


@dataclass(frozen=True, slots=True, eq=False)
class EstimateQuality(TopicRecord):
    """Validity, condition, eq. (22) error bounds and eq. (23) chi of each estimate."""

    valid: bool
    condition: float
    force_bound_n: float
    moment_bound_nm: float
    chi: float

    topic = "/wrench/estimate/quality"
    schema_name = "continuum_wrench_msgs/msg/EstimateQuality"
    msgdef = ESTIMATE_QUALITY_MSGDEF
    view = View("quality", series=True)
    cdr_encode = staticmethod(cdr.encode_estimate_quality)
    cdr_fields = staticmethod(cdr.estimate_quality)
    cdr_layout = staticmethod(cdr.estimate_quality_layout)
    cdr_columns = _columns(*ESTIMATE_QUALITY_FIELDS)

    @classmethod
    def _checked(cls, r: Any) -> tuple[bool, float, float, float, float]:
        topic = cls.topic
        return (
            bool(r.valid),
            _float(r.condition, topic, "condition"),
            _float(r.force_bound_n, topic, "force_bound_n"),
            _float(r.moment_bound_nm, topic, "moment_bound_nm"),
            _float(r.chi, topic, "chi"),
        )

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        header = _header(stamp_ns)
        return {"header": header, **dict(zip(cls.record_keys, cls._checked(r), strict=True))}

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        sec, nsec = _sec_nsec(stamp_ns)
        return cdr.pack_estimate_quality(sec, nsec, FRAME_ID, *cls._checked(r))

    @classmethod
    def from_message(cls, m: Any) -> EstimateQuality:
        return cls(bool(m.valid), m.condition, m.force_bound_n, m.moment_bound_nm, m.chi)


class _JointState(TopicRecord):
    """Named joint values in a sensor_msgs/msg/JointState (velocity empty)."""

    __slots__ = ()

    schema_name = "sensor_msgs/msg/JointState"
    msgdef = JOINT_STATE_MSGDEF
    cdr_encode = staticmethod(cdr.encode_joint_state)

    @classmethod
    def _joints(
        cls, names: Any, key: str, position: Any, effort: Any = None
    ) -> tuple[tuple[str, ...], list[float], list[float]]:
        """``names`` with their ``position`` (the record's ``key``) and, if given,
        ``effort``, checked: each the length of the names."""
        topic = cls.topic
        name = _strings(names, topic, "name")
        n = len(name)
        pos = _floats(position, topic, key, n)
        return name, pos, [] if effort is None else _floats(effort, topic, "effort", n)

    @classmethod
    def _checked(cls, r: Any) -> tuple[tuple[str, ...], list[float], list[float]]:
        raise NotImplementedError

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        name, pos, eff = cls._checked(r)
        header = _header(stamp_ns)
        msg = {"name": list(name), "position": pos, "velocity": [], "effort": eff}
        return {"header": header, **msg}

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        name, pos, eff = cls._checked(r)
        return cdr.pack_joint_state(*_sec_nsec(stamp_ns), FRAME_ID, name, pos, (), eff)


@dataclass(frozen=True, slots=True, eq=False)
class BackboneState(_JointState):
    """Per backbone (name s1b1, ...): actuator displacement position in m, backbone force
    effort in N."""

    name: Sequence[str]
    position: Vector
    effort: Vector

    topic = "/backbone/state"
    view = View("backbone", series=True)
    cdr_fields = staticmethod(cdr.backbone_state)
    cdr_layout = staticmethod(cdr.joint_state_layout)
    cdr_columns = _columns("position", "effort")

    @classmethod
    def _checked(cls, r: Any) -> tuple[tuple[str, ...], list[float], list[float]]:
        return cls._joints(r.name, "position", r.position, r.effort)

    @classmethod
    def from_message(cls, m: Any) -> BackboneState:
        return cls(list(m.name), list(m.position), list(m.effort))


@dataclass(frozen=True, slots=True, eq=False)
class RobotConfiguration(_JointState):
    """The configuration psi (names theta1L, delta1, ...), position in rad."""

    name: Sequence[str]
    psi_rad: Vector

    topic = "/robot/configuration"
    cdr_fields = staticmethod(cdr.configuration)
    cdr_layout = staticmethod(cdr.joint_state_layout)
    cdr_columns = _columns(position="psi_rad")

    @classmethod
    def _checked(cls, r: Any) -> tuple[tuple[str, ...], list[float], list[float]]:
        return cls._joints(r.name, "psi_rad", r.psi_rad)

    @classmethod
    def from_message(cls, m: Any) -> RobotConfiguration:
        return cls(list(m.name), list(m.position))


@dataclass(frozen=True, slots=True, eq=False)
class LoadCellRaw(TopicRecord):
    """A raw load-cell board sample: sequence number, ADC counts, status flags."""

    seq: int
    counts: Sequence[int] | np.ndarray
    status: Sequence[int] | np.ndarray

    topic = "/loadcell/raw"
    schema_name = "continuum_wrench_msgs/msg/LoadCellRaw"
    msgdef = LOADCELL_RAW_MSGDEF
    cdr_encode = staticmethod(cdr.encode_loadcell_raw)
    cdr_fields = staticmethod(cdr.loadcell_raw)
    cdr_layout = staticmethod(cdr.loadcell_raw_layout)
    cdr_columns = _columns("seq", "counts", "status")

    @classmethod
    def _checked(cls, r: Any) -> tuple[int, list[int], list[int]]:
        topic = cls.topic
        counts = _ints(r.counts, topic, "counts", 0, 0xFFFF)
        status = _ints(r.status, topic, "status", 0, 0xFF)
        return _int(r.seq, topic, "seq", *_U32), counts, status

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        seq, counts, status = cls._checked(r)
        return {"header": _header(stamp_ns), "seq": seq, "counts": counts, "status": status}

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        seq, counts, status = cls._checked(r)
        return cdr.pack_loadcell_raw(*_sec_nsec(stamp_ns), FRAME_ID, seq, counts, status)

    @classmethod
    def from_message(cls, m: Any) -> LoadCellRaw:
        return cls(m.seq, list(m.counts), list(m.status))


#: ``Log.name`` of the service's events: the logger, as ROS 2 names it
LOGGER_NAME = "continuum_wrench"


def _event_fields(name: str, msg: str) -> tuple[str, str]:
    """(code, text) of a Log's name and msg: ``msg`` = ``"CODE: text"`` under the logger's
    name; a recording from before issue 17 has the code in ``name`` and the text in ``msg``."""
    if name == LOGGER_NAME or name.startswith(LOGGER_NAME + "."):
        code, sep, text = msg.partition(": ")
        return (code, text) if sep else ("", msg)
    return name, msg


@dataclass(frozen=True, slots=True, eq=False)
class Event(TopicRecord):
    """Service events: level (debug/info/warn/error/fatal), code and text, in Log.msg as
    ``"CODE: text"`` with Log.name the logger (``continuum_wrench``)."""

    level: str
    code: str
    text: str

    topic = "/events"
    schema_name = "rcl_interfaces/msg/Log"
    msgdef = LOG_MSGDEF
    view = View("event")

    @classmethod
    def _checked(cls, r: Any) -> tuple[int, str]:
        topic = cls.topic
        level, code, text = r.level, r.code, r.text
        if level not in LOG_LEVELS:
            raise BadRecordError(
                f"{topic}.level must be one of {sorted(LOG_LEVELS)}, got {level!r}"
            )
        if not isinstance(code, str) or not isinstance(text, str):
            raise BadRecordError(f"{topic}.code and {topic}.text must be strings")
        if ": " in code or not code:
            raise BadRecordError(f"{topic}.code must be non-empty without ': ', got {code!r}")
        return LOG_LEVELS[level], f"{code}: {text}"

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        level, msg = cls._checked(r)
        return {
            "stamp": _stamp(stamp_ns),
            "level": level,
            "name": LOGGER_NAME,
            "msg": msg,
            "file": "",
            "function": "",
            "line": 0,
        }

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        level, msg = cls._checked(r)
        return cdr.pack_log(*_sec_nsec(stamp_ns), level, LOGGER_NAME, msg)

    @classmethod
    def from_message(cls, m: Any) -> Event:
        return cls(_LEVEL_NAMES.get(m.level, str(m.level)), *_event_fields(m.name, m.msg))


@dataclass(frozen=True, slots=True, eq=False)
class CycleTiming(TopicRecord):
    """Per-cycle latency: sample arrival and estimate publication, monotonic ns."""

    arrival_ns: int
    published_ns: int
    seq: int

    topic = "/timing"
    schema_name = "continuum_wrench_msgs/msg/CycleTiming"
    msgdef = CYCLE_TIMING_MSGDEF
    cdr_encode = staticmethod(cdr.encode_cycle_timing)

    @classmethod
    def _checked(cls, r: Any) -> tuple[int, int, int]:
        topic = cls.topic
        return (
            _int(r.arrival_ns, topic, "arrival_ns", *_I64),
            _int(r.published_ns, topic, "published_ns", *_I64),
            _int(r.seq, topic, "seq", *_U32),
        )

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        return dict(zip(cls.record_keys, cls._checked(r), strict=True))

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        return cdr.pack_cycle_timing(*cls._checked(r))

    @classmethod
    def from_message(cls, m: Any) -> CycleTiming:
        return cls(m.arrival_ns, m.published_ns, m.seq)


@dataclass(frozen=True, slots=True, eq=False)
class _Pose(TopicRecord):
    """A pose: position (m) and orientation quaternion w x y z."""

    position_m: Vector
    orientation_wxyz: Vector

    msgdef = POSE_STAMPED_MSGDEF
    schema_name = "geometry_msgs/msg/PoseStamped"

    @classmethod
    def _checked(cls, r: Any) -> tuple[list[float], list[float]]:
        topic = cls.topic
        p = _floats(r.position_m, topic, "position_m", 3)
        return p, _floats(r.orientation_wxyz, topic, "orientation_wxyz", 4)

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        p, q = cls._checked(r)
        pose = {"position": _xyz(p), "orientation": {**_xyz(q[1:]), "w": q[0]}}
        return {"header": _header(stamp_ns), "pose": pose}

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        p, q = cls._checked(r)
        return cdr.pack_pose_stamped(*_sec_nsec(stamp_ns), FRAME_ID, p, [*q[1:], q[0]])

    @classmethod
    def from_message(cls: type[R], m: Any) -> R:
        q = m.pose.orientation
        return cls(_vector(m.pose.position), [q.w, *_vector(q)])  # type: ignore[call-arg]


@dataclass(frozen=True, slots=True, eq=False)
class TeleopTarget(_Pose):
    """Teleoperation: the tip pose the master commands, {b1} (m; quaternion w x y z)."""

    topic = "/teleop/target"


@dataclass(frozen=True, slots=True, eq=False)
class TeleopTip(_Pose):
    """Teleoperation: the tip pose from the measured actuator positions, {b1}."""

    topic = "/teleop/tip"


#: TeleopStatus fields before its counters
_TELEOP_STATE = ("state", "coupled", "deadman", "session", "command_seq", "command_age_ns")


@dataclass(frozen=True, slots=True, eq=False)
class TeleopStatus(TopicRecord):
    """Teleoperation supervisor state, newest command, link drop and refusal counters.

    The counters after ``command_age_ns`` are cumulative: accepted datagrams, the master
    link's drops per category (``teleop.link.DROP_CATEGORIES``), feedback sent, refusals.
    """

    state: int
    coupled: bool
    deadman: bool
    session: int
    command_seq: int
    command_age_ns: int
    accepted: int
    malformed: int
    forged: int
    ended_session: int
    foreign_session: int
    replayed: int
    stale: int
    invalid: int
    feedback_sent: int
    refused_position: int
    refused_force: int
    refused_limits: int

    topic = "/teleop/status"
    schema_name = "continuum_wrench_msgs/msg/TeleopStatus"

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        topic = cls.topic
        msg: dict[str, Any] = {
            "header": _header(stamp_ns),
            "state": _int(r.state, topic, "state", 0, 255),
            "coupled": bool(r.coupled),
            "deadman": bool(r.deadman),
            "session": _int(r.session, topic, "session", *_U64),
            "command_seq": _int(r.command_seq, topic, "command_seq", *_U64),
            "command_age_ns": _int(r.command_age_ns, topic, "command_age_ns", *_I64),
        }
        for name in TELEOP_COUNTERS:
            msg[name] = _int(getattr(r, name), topic, name, *_U64)
        return msg

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        m = cls.message(stamp_ns, r)
        head = [m[k] for k in _TELEOP_STATE]
        counters = [m[k] for k in TELEOP_COUNTERS]
        return cdr.pack_teleop_status(*_sec_nsec(stamp_ns), FRAME_ID, head, counters)

    @classmethod
    def from_message(cls, m: Any) -> TeleopStatus:
        out = {k: getattr(m, k) for k in cls.record_keys}
        out["coupled"], out["deadman"] = bool(m.coupled), bool(m.deadman)
        return cls(**out)


#: the counters of /teleop/status, in message order (TeleopStatus's last fields)
TELEOP_COUNTERS: tuple[str, ...] = tuple(
    f.name for f in fields(TeleopStatus) if f.name not in _TELEOP_STATE
)

TELEOP_STATUS_MSGDEF = _msgdef(
    """# Teleoperation supervisor state and master-link counters (continuum_wrench.teleop).
# state: 0 DISABLED, 1 ARMED, 2 ENGAGED, 3 HOLD, 4 FAULT; coupled: master motion moves the tip
# command_age_ns: loop time minus the newest accepted command's arrival (-1: none)
# counters (cumulative): accepted datagrams, drops per category, feedback sent, refusals
std_msgs/Header header
uint8 state
bool coupled
bool deadman
uint64 session
uint64 command_seq
int64 command_age_ns
"""
    + "\n".join(f"uint64 {name}" for name in TELEOP_COUNTERS),
    _HEADER,
    _TIME,
)
TeleopStatus.msgdef = TELEOP_STATUS_MSGDEF


@dataclass(frozen=True, slots=True, eq=False)
class RobotShape(TopicRecord):
    """Display only: backbone centre lines and disk poses in the base frame, m.

    Too large at the control rate to record, so recorders skip it.
    ``points``: (N, 3) centre line in m, or a list of such polylines (one per backbone);
    ``disk_frames``: optional (K, 4, 4) homogeneous disk poses in the base frame, the last
    one being the end disk; the service also sends the disk positions and rotations and
    the estimate's wrench.
    """

    points: Any
    disk_frames: Any = None
    disk_positions: Any = None
    disk_rotations: Any = None
    force_n: Vector | None = None
    torque_nm: Vector | None = None

    topic = "/robot/shape"
    recorded = False
    view = View("shape")


LOADCELL_TARE_MSGDEF = _msgdef(
    """# A tare of the load cells (continuum-wrench): from this stamp on, channel k reads
# (counts - offset) * gain - tare_n[k]. mean_counts: the counts averaged at no external
# load; expected_n: the forces they must read (0, or eq. 13's at the tare's pose).
std_msgs/Header header
float64[] mean_counts
float64[] expected_n
float64[] tare_n""",
    _HEADER,
    _TIME,
)


@dataclass(frozen=True, slots=True, eq=False)
class LoadCellTare(TopicRecord):
    """A tare of the load cells: the mean counts, the forces they read from then on and the
    resulting tare_n, N (replay re-tares from it, so a run with a tare replays bit-exact)."""

    mean_counts: Vector
    expected_n: Vector
    tare_n: Vector

    topic = "/loadcell/tare"
    schema_name = "continuum_wrench_msgs/msg/LoadCellTare"
    msgdef = LOADCELL_TARE_MSGDEF

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        t = cls.topic
        return {
            "header": _header(stamp_ns),
            "mean_counts": _floats(r.mean_counts, t, "mean_counts"),
            "expected_n": _floats(r.expected_n, t, "expected_n"),
            "tare_n": _floats(r.tare_n, t, "tare_n"),
        }

    @classmethod
    def from_message(cls, m: Any) -> LoadCellTare:
        return cls(list(m.mean_counts), list(m.expected_n), list(m.tare_n))


# --- frames, the 3D scene and raw CAN frames -------------------------------------------

_TRANSFORM_DEPS = (
    """MSG: geometry_msgs/TransformStamped
std_msgs/Header header
string child_frame_id
geometry_msgs/Transform transform""",
    _HEADER,
    _TIME,
    """MSG: geometry_msgs/Transform
geometry_msgs/Vector3 translation
geometry_msgs/Quaternion rotation""",
    _VECTOR3,
    """MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w""",
)

#: tf2_msgs/msg/TFMessage as ros2 bag embeds it
TF_MESSAGE_MSGDEF = _msgdef("geometry_msgs/TransformStamped[] transforms", *_TRANSFORM_DEPS)

#: visualization_msgs/msg/MarkerArray (ROS 2 Humble and later) as ros2 bag embeds it
MARKER_ARRAY_MSGDEF = _msgdef(
    "visualization_msgs/Marker[] markers",
    """MSG: visualization_msgs/Marker
int32 ARROW=0
int32 CUBE=1
int32 SPHERE=2
int32 CYLINDER=3
int32 LINE_STRIP=4
int32 LINE_LIST=5
int32 CUBE_LIST=6
int32 SPHERE_LIST=7
int32 POINTS=8
int32 TEXT_VIEW_FACING=9
int32 MESH_RESOURCE=10
int32 TRIANGLE_LIST=11
int32 ADD=0
int32 MODIFY=0
int32 DELETE=2
int32 DELETEALL=3
std_msgs/Header header
string ns
int32 id
int32 type
int32 action
geometry_msgs/Pose pose
geometry_msgs/Vector3 scale
std_msgs/ColorRGBA color
builtin_interfaces/Duration lifetime
bool frame_locked
geometry_msgs/Point[] points
std_msgs/ColorRGBA[] colors
string texture_resource
sensor_msgs/CompressedImage texture
visualization_msgs/UVCoordinate[] uv_coordinates
string text
string mesh_resource
visualization_msgs/MeshFile mesh_file
bool mesh_use_embedded_materials""",
    _HEADER,
    _TIME,
    """MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation""",
    """MSG: geometry_msgs/Point
float64 x
float64 y
float64 z""",
    """MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w""",
    _VECTOR3,
    """MSG: std_msgs/ColorRGBA
float32 r
float32 g
float32 b
float32 a""",
    """MSG: builtin_interfaces/Duration
int32 sec
uint32 nanosec""",
    """MSG: sensor_msgs/CompressedImage
std_msgs/Header header
string format
uint8[] data""",
    """MSG: visualization_msgs/UVCoordinate
float32 u
float32 v""",
    """MSG: visualization_msgs/MeshFile
string filename
uint8[] data""",
)

#: can_msgs/msg/Frame (ros-industrial ros_canopen, as ros2_socketcan publishes it)
CAN_FRAME_MSGDEF = _msgdef(
    """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data""",
    _HEADER,
    _TIME,
)


def _quat_xyzw(q: Sequence[float]) -> dict[str, float]:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


#: One transform of a TF record: (parent frame, child frame, translation m (3),
#: rotation quaternion x y z w (4)), the order geometry_msgs/Transform has.
Transform: TypeAlias = tuple[str, str, Sequence[float], Sequence[float]]


@dataclass(frozen=True, slots=True, eq=False)
class _Transforms(TopicRecord):
    """Frames: a list of (parent, child, translation m, rotation x y z w)."""

    transforms: Sequence[Transform]

    schema_name = "tf2_msgs/msg/TFMessage"
    msgdef = TF_MESSAGE_MSGDEF
    cdr_fields = staticmethod(cdr.tf_message)

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        topic = cls.topic
        out = []
        if isinstance(r.transforms, (str, bytes, Mapping)):
            raise BadRecordError(f"{topic} transforms must be a list of transforms")
        for k, t in enumerate(r.transforms):
            try:
                parent, child, xyz, quat = t
            except (TypeError, ValueError):
                raise BadRecordError(
                    f"{topic} transform {k} must be (parent, child, translation, rotation)"
                ) from None
            if not (isinstance(parent, str) and isinstance(child, str) and parent and child):
                raise BadRecordError(f"{topic} transform {k}: frame names must be strings")
            xyz = _floats(xyz, topic, f"transforms[{k}] translation", 3)
            quat = _floats(quat, topic, f"transforms[{k}] rotation", 4)
            out.append(
                {
                    "header": _header(stamp_ns, parent),
                    "child_frame_id": child,
                    "transform": {"translation": _xyz(xyz), "rotation": _quat_xyzw(quat)},
                }
            )
        return {"transforms": out}

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        m = cls.message(stamp_ns, r)  # validated
        rows = []
        for t in m["transforms"]:
            tr, rot = t["transform"]["translation"], t["transform"]["rotation"]
            rows.append(
                (
                    t["header"]["frame_id"],
                    t["child_frame_id"],
                    (tr["x"], tr["y"], tr["z"]),
                    (rot["x"], rot["y"], rot["z"], rot["w"]),
                )
            )
        return cdr.pack_tf_message(*_sec_nsec(stamp_ns), rows)

    @classmethod
    def from_message(cls: type[R], m: Any) -> R:
        transforms = []
        for t in m.transforms:
            q = t.transform.rotation
            transforms.append(
                (
                    t.header.frame_id,
                    t.child_frame_id,
                    _vector(t.transform.translation),
                    [q.x, q.y, q.z, q.w],
                )
            )
        return cls(tuple(transforms))  # type: ignore[call-arg]


@dataclass(frozen=True, slots=True, eq=False)
class Tf(_Transforms):
    """The moving frames (tf2): base -> each segment's end disk (``disk_k``) and base ->
    ``wrench_point``, the wrench's moment point (the end-disk centre) with the base's axes."""

    topic = "/tf"


@dataclass(frozen=True, slots=True, eq=False)
class TfStatic(_Transforms):
    """The fixed frames (tf2, latched): the last end disk -> ``probe_tip``."""

    topic = "/tf_static"
    latched = True


#: the wrench arrow of :class:`RobotMarkers`: metres of arrow per newton
ARROW_M_PER_N = 0.05
_MARKER_BACKBONE, _MARKER_DISK, _MARKER_FORCE = "backbone", "disk", "force"
_LINE_STRIP, _CYLINDER, _ARROW = 4, 3, 0
_BACKBONE_WIDTH_M = 0.0008
_DISK_THICKNESS_M = 0.0015


def _marker(
    stamp_ns: int,
    ns: str,
    mid: int,
    kind: int,
    scale: Sequence[float],
    rgba: Sequence[float],
    *,
    position: Sequence[float] = (0.0, 0.0, 0.0),
    orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    points: Sequence[Sequence[float]] = (),
) -> dict[str, Any]:
    return {
        "header": _header(stamp_ns),
        "ns": ns,
        "id": mid,
        "type": kind,
        "action": 0,
        "pose": {"position": _xyz(position), "orientation": _quat_xyzw(orientation_xyzw)},
        "scale": _xyz(scale),
        "color": dict(zip("rgba", map(float, rgba), strict=True)),
        "lifetime": {"sec": 0, "nanosec": 0},
        "frame_locked": False,
        "points": [_xyz(p) for p in points],
        "colors": [],
        "texture_resource": "",
        "texture": {"header": _header(0, ""), "format": "", "data": b""},
        "uv_coordinates": [],
        "text": "",
        "mesh_resource": "",
        "mesh_file": {"filename": "", "data": b""},
        "mesh_use_embedded_materials": False,
    }


def rotation_to_quaternion_xyzw(r: Any) -> list[float]:
    """The unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(r, dtype=np.float64).reshape(3, 3)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        w = np.sqrt(1.0 + tr) * 2.0
        q = [(m[2, 1] - m[1, 2]) / w, (m[0, 2] - m[2, 0]) / w, (m[1, 0] - m[0, 1]) / w, w / 4]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return [float(v) for v in q]


def quaternion_xyzw_to_rotation(q: Sequence[float]) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True, slots=True, eq=False)
class RobotMarkers(TopicRecord):
    """The robot and its wrench for a 3D panel (visualization_msgs/MarkerArray, base frame):
    a line strip per polyline given (the service gives the centre line), a disk per
    segment's end disk and the force as an arrow from the moment point (``ARROW_M_PER_N``
    m per N).

    ``backbones``: a list of (N, 3) polylines, m; ``disk_positions`` (K, 3), m;
    ``disk_rotations`` (K, 3, 3); ``disk_radius_m`` the disks' radius; ``force_n`` (3,).
    """

    backbones: Sequence[Any]
    disk_positions: Any
    disk_rotations: Any
    disk_radius_m: float
    force_n: Vector

    topic = "/robot/markers"
    schema_name = "visualization_msgs/msg/MarkerArray"
    msgdef = MARKER_ARRAY_MSGDEF

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        topic = cls.topic
        markers = []
        lines = [r.backbones] if np.ndim(r.backbones) == 2 else list(r.backbones)
        for k, line in enumerate(lines):
            pts = np.asarray(line, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
                raise BadRecordError(f"{topic} backbone {k} must be a finite (N, 3) polyline")
            width = (_BACKBONE_WIDTH_M,) * 3
            grey = (0.75, 0.75, 0.78, 1.0)
            markers.append(
                _marker(stamp_ns, _MARKER_BACKBONE, k, _LINE_STRIP, width, grey, points=pts)
            )
        pos = np.asarray(r.disk_positions, dtype=np.float64).reshape(-1, 3)
        rots = np.asarray(r.disk_rotations, dtype=np.float64).reshape(-1, 3, 3)
        if len(pos) != len(rots) or not (np.isfinite(pos).all() and np.isfinite(rots).all()):
            raise BadRecordError(f"{topic} needs one finite rotation per disk position")
        d = 2.0 * _float(r.disk_radius_m, topic, "disk_radius_m")
        for k, (p, rot) in enumerate(zip(pos, rots, strict=True)):
            markers.append(
                _marker(
                    stamp_ns,
                    _MARKER_DISK,
                    k,
                    _CYLINDER,
                    (d, d, _DISK_THICKNESS_M),
                    (0.30, 0.55, 0.85, 0.9),
                    position=p,
                    orientation_xyzw=rotation_to_quaternion_xyzw(rot),
                )
            )
        f = np.asarray(_floats(r.force_n, topic, "force_n", 3))
        start = pos[-1] if len(pos) else np.zeros(3)
        markers.append(
            _marker(
                stamp_ns,
                _MARKER_FORCE,
                0,
                _ARROW,
                (0.0015, 0.003, 0.004),  # shaft diameter, head diameter, head length
                (0.95, 0.35, 0.15, 1.0),
                points=(start, start + ARROW_M_PER_N * f),
            )
        )
        return {"markers": markers}

    @classmethod
    def from_message(cls, m: Any) -> RobotMarkers:
        """The geometry back, as lists (the force to rounding: the arrow's tip is the
        moment point + ``ARROW_M_PER_N`` * force)."""
        lines: list[list[list[float]]] = []
        pos: list[list[float]] = []
        rots: list[list[list[float]]] = []
        radius, force = 0.0, [0.0, 0.0, 0.0]
        for mk in m.markers:
            if mk.ns == _MARKER_BACKBONE:
                lines.append([_vector(p) for p in mk.points])
            elif mk.ns == _MARKER_DISK:
                o = mk.pose.orientation
                pos.append(_vector(mk.pose.position))
                rots.append(quaternion_xyzw_to_rotation([o.x, o.y, o.z, o.w]).tolist())
                radius = mk.scale.x / 2.0
            elif mk.ns == _MARKER_FORCE and len(mk.points) == 2:
                a, b = (np.array(_vector(p)) for p in mk.points)
                force = ((b - a) / ARROW_M_PER_N).tolist()
        return cls(lines, pos, rots, radius, force)


@dataclass(frozen=True, slots=True, eq=False)
class _CanFrame(TopicRecord):
    """One raw CAN frame (can_msgs/msg/Frame, as ros2_socketcan publishes it): the stamp is
    the bus's time of the frame, ``frame_id`` the bus's name; ``data`` up to 8 bytes."""

    id: int
    is_rtr: bool
    is_extended: bool
    is_error: bool
    dlc: int
    data: bytes
    frame_id: str = "can"

    schema_name = "can_msgs/msg/Frame"
    msgdef = CAN_FRAME_MSGDEF

    @classmethod
    def message(cls, stamp_ns: int, r: Any) -> dict[str, Any]:
        """``data`` is padded with zeros to the message's eight bytes (``dlc`` says how many
        count); an id must fit 11 bits, or 29 when ``is_extended`` (or ``is_error``: the
        error class bits); a remote frame carries no data."""
        topic = cls.topic
        ext, err, rtr = bool(r.is_extended), bool(r.is_error), bool(r.is_rtr)
        cid = _int(r.id, topic, "id", 0, (1 << 29) - 1 if ext or err else (1 << 11) - 1)
        dlc = _int(r.dlc, topic, "dlc", 0, 8)
        try:
            data = bytes(r.data)
        except (TypeError, ValueError):
            raise BadRecordError(
                f"{topic}.data must be bytes, got {type(r.data).__name__}"
            ) from None
        if len(data) > 8:
            raise BadRecordError(
                f"{topic}.data has {len(data)} bytes; can_msgs/msg/Frame carries at most 8"
            )
        if rtr and data:
            raise BadRecordError(f"{topic}: a remote frame carries no data, got {len(data)} bytes")
        if not rtr and len(data) != dlc:
            raise BadRecordError(f"{topic}: dlc {dlc} for {len(data)} data bytes")
        if not isinstance(r.frame_id, str):
            raise BadRecordError(f"{topic}.frame_id must be a string, got {r.frame_id!r}")
        return {
            "header": _header(stamp_ns, r.frame_id),
            "id": cid,
            "is_rtr": rtr,
            "is_extended": ext,
            "is_error": err,
            "dlc": dlc,
            "data": data.ljust(8, b"\0"),
        }

    @classmethod
    def cdr_pack(cls, stamp_ns: int, r: Any) -> bytes:  # type: ignore[override]
        m = cls.message(stamp_ns, r)
        return cdr.pack_can_frame(
            *_sec_nsec(stamp_ns),
            m["header"]["frame_id"],
            m["id"],
            m["is_rtr"],
            m["is_extended"],
            m["is_error"],
            m["dlc"],
            m["data"],
        )

    @classmethod
    def from_message(cls: type[R], m: Any) -> R:
        """Data cut to ``dlc`` bytes (none for a remote frame)."""
        rtr, dlc = bool(m.is_rtr), int(m.dlc)
        data = b"" if rtr else bytes(m.data)[:dlc]
        ext, err = bool(m.is_extended), bool(m.is_error)
        return cls(int(m.id), rtr, ext, err, dlc, data, str(m.header.frame_id))  # type: ignore[call-arg]


@dataclass(frozen=True, slots=True, eq=False)
class CanRx(_CanFrame):
    """Raw CAN frames the host received (``run --record-can``)."""

    topic = "/can/rx"


@dataclass(frozen=True, slots=True, eq=False)
class CanTx(_CanFrame):
    """Raw CAN frames the host sent (``run --record-can``)."""

    topic = "/can/tx"


def _fast_init(cls: type[TopicRecord]) -> None:
    """Give a frozen slots record class an ``__init__`` that stores its fields through their
    slot descriptors: the same signature and the same instance as the dataclass's own, at
    about a quarter of its cost (which goes through ``object.__setattr__`` once per field).
    The service builds seven records per 1 kHz cycle, so this keeps the loop as cheap as it
    was with dicts."""
    params, body, ns = [], [], {}
    for i, f in enumerate(fields(cls)):  # type: ignore[arg-type]
        if f.default is not MISSING:
            ns[f"_d{i}"] = f.default
            params.append(f"{f.name}=_d{i}")
        elif f.default_factory is not MISSING:
            raise TypeError(f"{cls.__name__}.{f.name}: records take no default factories")
        else:
            params.append(f.name)
        ns[f"_s{i}"] = getattr(cls, f.name).__set__  # the slot's member descriptor
        body.append(f"    _s{i}(self, {f.name})")
    src = f"def __init__(self, {', '.join(params)}):\n" + "\n".join(body) + "\n"
    exec(src, ns)  # generated from the field names, as dataclasses does
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[misc]


def table(*classes: type[TopicRecord]) -> dict[str, type[TopicRecord]]:
    """The topic table of these record classes, by topic name (fills in their keys and
    their fast constructor)."""
    out: dict[str, type[TopicRecord]] = {}
    for cls in classes:
        if cls.topic in out:
            raise ValueError(f"two record classes for {cls.topic}")
        _fast_init(cls)
        cls.doc = " ".join((cls.__doc__ or "").split("\n\n")[0].split())
        cls.record_keys = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
        cls._keyset = frozenset(cls.record_keys)
        cls._required = frozenset(
            f.name
            for f in fields(cls)  # type: ignore[arg-type]
            if f.default is MISSING and f.default_factory is MISSING
        )
        out[cls.topic] = cls
    return out


#: Every topic, recorded or display-only, by name: the one table.
RECORD_TYPES: dict[str, type[TopicRecord]] = table(
    WrenchEstimate,
    EstimateQuality,
    BackboneState,
    LoadCellRaw,
    RobotConfiguration,
    Event,
    SimTruthWrench,
    CycleTiming,
    TeleopTarget,
    TeleopTip,
    TeleopFeedback,
    TeleopStatus,
    RobotShape,
    Tf,
    TfStatic,
    RobotMarkers,
    CanRx,
    CanTx,
    LoadCellTare,
)

#: A row of :data:`TOPICS`: a record class.
TopicSpec: TypeAlias = type[TopicRecord]

#: Every recorded topic, by name (the table's rows a recorder stores, in table order).
TOPICS: dict[str, TopicSpec] = {t: c for t, c in RECORD_TYPES.items() if c.recorded}

#: Topics that live views use but recorders do not store (too large at the control rate).
DISPLAY_TOPICS: frozenset[str] = frozenset(t for t, c in RECORD_TYPES.items() if not c.recorded)

#: The topics a file must contain for a replay to re-run the estimator.
REPLAY_TOPICS: tuple[str, ...] = (LoadCellRaw.topic, BackboneState.topic, RobotConfiguration.topic)


def spec(topic: str) -> TopicSpec:
    """The record class of recorded ``topic``; UnknownTopicError names the known topics."""
    try:
        return TOPICS[topic]
    except (KeyError, TypeError):
        known = ", ".join(sorted(TOPICS))
        raise UnknownTopicError(f"unknown topic {topic!r}; known topics: {known}") from None


def check_record(topic: str, stamp_ns: int, record: Any) -> dict[str, Any]:
    """The message dict of ``record`` for ``topic`` (raises BadRecordError /
    UnknownTopicError); ``record`` is the topic's record or a mapping with its keys."""
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int):
        raise BadRecordError(f"stamp_ns must be an int (ns), got {stamp_ns!r}")
    cls = spec(topic)
    return cls.message(stamp_ns, cls.coerce(record))
