"""The one table of recorded topics: topic -> ROS 2 schema name, message definition, codec.

Every topic the service publishes is listed here once. Each entry says which ROS 2 message
type carries it in an MCAP file (standard types where they exist, self-describing
``continuum_wrench_msgs`` definitions otherwise), how a record (a plain mapping with units in
its key names) becomes a message, and how a decoded message becomes the same record again.

Records are what sinks receive (``publish(topic, stamp_ns, record)``); the header stamp of a
message is always the ``stamp_ns`` it was published with, so records carry no time of their
own.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from continuum_wrench.errors import BadRecordError, UnknownTopicError

__all__ = [
    "CYCLE_TIMING_MSGDEF",
    "DISPLAY_TOPICS",
    "ESTIMATE_QUALITY_MSGDEF",
    "JOINT_STATE_MSGDEF",
    "LOADCELL_RAW_MSGDEF",
    "LOG_LEVELS",
    "LOG_MSGDEF",
    "POSE_STAMPED_MSGDEF",
    "REPLAY_TOPICS",
    "TELEOP_COUNTERS",
    "TELEOP_STATUS_MSGDEF",
    "TOPICS",
    "WRENCH_STAMPED_MSGDEF",
    "TopicSpec",
    "check_record",
    "spec",
]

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

#: drop categories of the master link, in /teleop/status (teleop.link.DROP_CATEGORIES)
TELEOP_COUNTERS = (
    "accepted",
    "malformed",
    "forged",
    "ended_session",
    "foreign_session",
    "replayed",
    "stale",
    "invalid",
    "feedback_sent",
    "refused_position",
    "refused_force",
    "refused_limits",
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

#: Event level names and their rcl_interfaces/msg/Log numbers.
LOG_LEVELS: dict[str, int] = {"debug": 10, "info": 20, "warn": 30, "error": 40, "fatal": 50}
_LEVEL_NAMES = {v: k for k, v in LOG_LEVELS.items()}


def _stamp(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    if not -(2**31) <= sec < 2**31:
        raise BadRecordError(f"stamp_ns {stamp_ns} does not fit a ROS 2 Time (int32 seconds)")
    return {"sec": sec, "nanosec": nsec}


def _header(stamp_ns: int, frame_id: str = "base") -> dict[str, Any]:
    return {"stamp": _stamp(stamp_ns), "frame_id": frame_id}


def _key(record: Mapping[str, Any], key: str, topic: str) -> Any:
    try:
        return record[key]
    except KeyError:
        raise BadRecordError(f"record for {topic} lacks key {key!r}") from None
    except TypeError:
        raise BadRecordError(
            f"record for {topic} must be a mapping, got {type(record).__name__}"
        ) from None


def _array_list(value: Any, kinds: str) -> list[Any] | None:
    """A 1-D numpy array of one of these dtype kinds as a list (its ``tolist``: the same
    Python numbers as converting each element, at a fraction of the cost), else None."""
    dtype = getattr(value, "dtype", None)
    if dtype is None or dtype.kind not in kinds or getattr(value, "ndim", None) != 1:
        return None
    out: list[Any] = value.tolist()
    return out


def _floats(value: Any, topic: str, key: str, length: int | None = None) -> list[float]:
    out = _array_list(value, "f")
    if out is None:
        try:
            out = [float(v) for v in value]
        except (TypeError, ValueError):
            raise BadRecordError(f"{topic}.{key} must be a sequence of numbers") from None
    if length is not None and len(out) != length:
        raise BadRecordError(f"{topic}.{key} must have {length} values, got {len(out)}")
    return out


def _ints(value: Any, topic: str, key: str, lo: int, hi: int) -> list[int]:
    out = _array_list(value, "iu")
    if out is None:
        try:
            out = [int(v) for v in value]
        except (TypeError, ValueError):
            raise BadRecordError(f"{topic}.{key} must be a sequence of integers") from None
    for v in out:
        if not lo <= v <= hi:
            raise BadRecordError(f"{topic}.{key} value {v} outside [{lo}, {hi}]")
    return out


def _int(value: Any, topic: str, key: str, lo: int, hi: int) -> int:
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


def _strings(value: Any, topic: str, key: str) -> list[str]:
    if isinstance(value, str) or not all(isinstance(v, str) for v in value):
        raise BadRecordError(f"{topic}.{key} must be a list of strings")
    return list(value)


# --- encoders: (topic, stamp_ns, record) -> message dict ----------------------------------


def _enc_wrench(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    f = _floats(_key(r, "force_n", topic), topic, "force_n", 3)
    t = _floats(_key(r, "torque_nm", topic), topic, "torque_nm", 3)
    return {
        "header": _header(stamp_ns),
        "wrench": {
            "force": {"x": f[0], "y": f[1], "z": f[2]},
            "torque": {"x": t[0], "y": t[1], "z": t[2]},
        },
    }


def _enc_quality(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "header": _header(stamp_ns),
        "valid": bool(_key(r, "valid", topic)),
        "condition": _float(_key(r, "condition", topic), topic, "condition"),
        "force_bound_n": _float(_key(r, "force_bound_n", topic), topic, "force_bound_n"),
        "moment_bound_nm": _float(_key(r, "moment_bound_nm", topic), topic, "moment_bound_nm"),
        "chi": _float(_key(r, "chi", topic), topic, "chi"),
    }


def _enc_backbone(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    names = _strings(_key(r, "name", topic), topic, "name")
    pos = _floats(_key(r, "position", topic), topic, "position", len(names))
    eff = _floats(_key(r, "effort", topic), topic, "effort", len(names))
    return {
        "header": _header(stamp_ns),
        "name": names,
        "position": pos,
        "velocity": [],
        "effort": eff,
    }


def _enc_configuration(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    names = _strings(_key(r, "name", topic), topic, "name")
    psi = _floats(_key(r, "psi_rad", topic), topic, "psi_rad", len(names))
    return {
        "header": _header(stamp_ns),
        "name": names,
        "position": psi,
        "velocity": [],
        "effort": [],
    }


def _enc_loadcell(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    counts = _ints(_key(r, "counts", topic), topic, "counts", 0, 0xFFFF)
    status = _ints(_key(r, "status", topic), topic, "status", 0, 0xFF)
    return {
        "header": _header(stamp_ns),
        "seq": _int(_key(r, "seq", topic), topic, "seq", 0, 0xFFFFFFFF),
        "counts": counts,
        "status": status,
    }


def _enc_event(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    level = _key(r, "level", topic)
    if level not in LOG_LEVELS:
        raise BadRecordError(f"{topic}.level must be one of {sorted(LOG_LEVELS)}, got {level!r}")
    code = _key(r, "code", topic)
    text = _key(r, "text", topic)
    if not isinstance(code, str) or not isinstance(text, str):
        raise BadRecordError(f"{topic}.code and {topic}.text must be strings")
    return {
        "stamp": _stamp(stamp_ns),
        "level": LOG_LEVELS[level],
        "name": code,
        "msg": text,
        "file": "",
        "function": "",
        "line": 0,
    }


def _enc_timing(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    i64 = (-(2**63), 2**63 - 1)
    return {
        "arrival_ns": _int(_key(r, "arrival_ns", topic), topic, "arrival_ns", *i64),
        "published_ns": _int(_key(r, "published_ns", topic), topic, "published_ns", *i64),
        "seq": _int(_key(r, "seq", topic), topic, "seq", 0, 0xFFFFFFFF),
    }


def _enc_pose(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    p = _floats(_key(r, "position_m", topic), topic, "position_m", 3)
    q = _floats(_key(r, "orientation_wxyz", topic), topic, "orientation_wxyz", 4)
    return {
        "header": _header(stamp_ns),
        "pose": {
            "position": {"x": p[0], "y": p[1], "z": p[2]},
            "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]},
        },
    }


def _enc_teleop_status(topic: str, stamp_ns: int, r: Mapping[str, Any]) -> dict[str, Any]:
    u64 = (0, 2**64 - 1)
    i64 = (-(2**63), 2**63 - 1)
    msg: dict[str, Any] = {
        "header": _header(stamp_ns),
        "state": _int(_key(r, "state", topic), topic, "state", 0, 255),
        "coupled": bool(_key(r, "coupled", topic)),
        "deadman": bool(_key(r, "deadman", topic)),
        "session": _int(_key(r, "session", topic), topic, "session", *u64),
        "command_seq": _int(_key(r, "command_seq", topic), topic, "command_seq", *u64),
        "command_age_ns": _int(_key(r, "command_age_ns", topic), topic, "command_age_ns", *i64),
    }
    for name in TELEOP_COUNTERS:
        msg[name] = _int(_key(r, name, topic), topic, name, *u64)
    return msg


# --- decoders: decoded ROS 2 message -> record ----------------------------------------------


def _dec_wrench(m: Any) -> dict[str, Any]:
    f, t = m.wrench.force, m.wrench.torque
    return {"force_n": [f.x, f.y, f.z], "torque_nm": [t.x, t.y, t.z]}


def _dec_quality(m: Any) -> dict[str, Any]:
    return {
        "valid": bool(m.valid),
        "condition": m.condition,
        "force_bound_n": m.force_bound_n,
        "moment_bound_nm": m.moment_bound_nm,
        "chi": m.chi,
    }


def _dec_backbone(m: Any) -> dict[str, Any]:
    return {"name": list(m.name), "position": list(m.position), "effort": list(m.effort)}


def _dec_configuration(m: Any) -> dict[str, Any]:
    return {"name": list(m.name), "psi_rad": list(m.position)}


def _dec_loadcell(m: Any) -> dict[str, Any]:
    return {"seq": m.seq, "counts": list(m.counts), "status": list(m.status)}


def _dec_event(m: Any) -> dict[str, Any]:
    return {"level": _LEVEL_NAMES.get(m.level, str(m.level)), "code": m.name, "text": m.msg}


def _dec_timing(m: Any) -> dict[str, Any]:
    return {"arrival_ns": m.arrival_ns, "published_ns": m.published_ns, "seq": m.seq}


def _dec_pose(m: Any) -> dict[str, Any]:
    p, q = m.pose.position, m.pose.orientation
    return {"position_m": [p.x, p.y, p.z], "orientation_wxyz": [q.w, q.x, q.y, q.z]}


def _dec_teleop_status(m: Any) -> dict[str, Any]:
    keys = ("state", "coupled", "deadman", "session", "command_seq", "command_age_ns")
    out = {k: getattr(m, k) for k in (*keys, *TELEOP_COUNTERS)}
    out["coupled"], out["deadman"] = bool(m.coupled), bool(m.deadman)
    return out


@dataclass(frozen=True)
class TopicSpec:
    """One row of the topic table."""

    topic: str
    schema_name: str
    msgdef: str
    keys: tuple[str, ...]
    encode: Callable[[str, int, Mapping[str, Any]], dict[str, Any]]
    decode: Callable[[Any], dict[str, Any]]
    doc: str


def _spec(topic: str, schema: str, msgdef: str, keys: Sequence[str], enc: Any, dec: Any, doc: str):
    return TopicSpec(topic, schema, msgdef, tuple(keys), enc, dec, doc)


#: Every recorded topic, by name.
TOPICS: dict[str, TopicSpec] = {
    s.topic: s
    for s in (
        _spec(
            "/wrench/estimate",
            "geometry_msgs/msg/WrenchStamped",
            WRENCH_STAMPED_MSGDEF,
            ("force_n", "torque_nm"),
            _enc_wrench,
            _dec_wrench,
            "estimated tip wrench in the base frame (frame_id 'base'), N and N m",
        ),
        _spec(
            "/wrench/estimate/quality",
            "continuum_wrench_msgs/msg/EstimateQuality",
            ESTIMATE_QUALITY_MSGDEF,
            ("valid", "condition", "force_bound_n", "moment_bound_nm", "chi"),
            _enc_quality,
            _dec_quality,
            "validity, condition, eq. (22) error bounds and eq. (23) chi of each estimate",
        ),
        _spec(
            "/backbone/state",
            "sensor_msgs/msg/JointState",
            JOINT_STATE_MSGDEF,
            ("name", "position", "effort"),
            _enc_backbone,
            _dec_backbone,
            "per backbone (name s1b1, ...): actuator displacement position in m, "
            "backbone force effort in N",
        ),
        _spec(
            "/loadcell/raw",
            "continuum_wrench_msgs/msg/LoadCellRaw",
            LOADCELL_RAW_MSGDEF,
            ("seq", "counts", "status"),
            _enc_loadcell,
            _dec_loadcell,
            "raw load-cell board sample: sequence number, ADC counts, status flags",
        ),
        _spec(
            "/robot/configuration",
            "sensor_msgs/msg/JointState",
            JOINT_STATE_MSGDEF,
            ("name", "psi_rad"),
            _enc_configuration,
            _dec_configuration,
            "configuration psi (names theta1L, delta1, ...), position in rad",
        ),
        _spec(
            "/events",
            "rcl_interfaces/msg/Log",
            LOG_MSGDEF,
            ("level", "code", "text"),
            _enc_event,
            _dec_event,
            "service events: level (debug/info/warn/error/fatal), code in Log.name, "
            "text in Log.msg",
        ),
        _spec(
            "/sim/truth/wrench",
            "geometry_msgs/msg/WrenchStamped",
            WRENCH_STAMPED_MSGDEF,
            ("force_n", "torque_nm"),
            _enc_wrench,
            _dec_wrench,
            "simulation only: the plant's true tip wrench, N and N m",
        ),
        _spec(
            "/timing",
            "continuum_wrench_msgs/msg/CycleTiming",
            CYCLE_TIMING_MSGDEF,
            ("arrival_ns", "published_ns", "seq"),
            _enc_timing,
            _dec_timing,
            "per-cycle latency: sample arrival and estimate publication, monotonic ns",
        ),
        _spec(
            "/teleop/target",
            "geometry_msgs/msg/PoseStamped",
            POSE_STAMPED_MSGDEF,
            ("position_m", "orientation_wxyz"),
            _enc_pose,
            _dec_pose,
            "teleoperation: the tip pose the master commands, {b1} (m; quaternion w x y z)",
        ),
        _spec(
            "/teleop/tip",
            "geometry_msgs/msg/PoseStamped",
            POSE_STAMPED_MSGDEF,
            ("position_m", "orientation_wxyz"),
            _enc_pose,
            _dec_pose,
            "teleoperation: the tip pose from the measured actuator positions, {b1}",
        ),
        _spec(
            "/teleop/feedback",
            "geometry_msgs/msg/WrenchStamped",
            WRENCH_STAMPED_MSGDEF,
            ("force_n", "torque_nm"),
            _enc_wrench,
            _dec_wrench,
            "teleoperation: the force feedback sent to the master (master frame), N and N m",
        ),
        _spec(
            "/teleop/status",
            "continuum_wrench_msgs/msg/TeleopStatus",
            TELEOP_STATUS_MSGDEF,
            (
                "state",
                "coupled",
                "deadman",
                "session",
                "command_seq",
                "command_age_ns",
                *TELEOP_COUNTERS,
            ),
            _enc_teleop_status,
            _dec_teleop_status,
            "teleoperation: supervisor state, newest command, link drop and refusal counters",
        ),
    )
}

#: Topics that live views use but recorders do not store (too large at the control rate).
#: ``/robot/shape``: ``points`` (N, 3) centre line in m, or a list of such polylines (one per
#: backbone); optional ``disk_frames`` (K, 4, 4) homogeneous disk poses in the base frame,
#: the last one being the end disk.
DISPLAY_TOPICS: frozenset[str] = frozenset({"/robot/shape"})

#: The topics a file must contain for a replay to re-run the estimator.
REPLAY_TOPICS: tuple[str, ...] = ("/loadcell/raw", "/backbone/state", "/robot/configuration")


def spec(topic: str) -> TopicSpec:
    """The table row of ``topic``; UnknownTopicError names the known topics otherwise."""
    try:
        return TOPICS[topic]
    except (KeyError, TypeError):
        known = ", ".join(sorted(TOPICS))
        raise UnknownTopicError(f"unknown topic {topic!r}; known topics: {known}") from None


def check_record(topic: str, stamp_ns: int, record: Mapping[str, Any]) -> dict[str, Any]:
    """Encode ``record`` for ``topic`` (raises BadRecordError / UnknownTopicError)."""
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int):
        raise BadRecordError(f"stamp_ns must be an int (ns), got {stamp_ns!r}")
    return spec(topic).encode(topic, stamp_ns, record)
