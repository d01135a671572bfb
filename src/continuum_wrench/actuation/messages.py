"""Logical messages exchanged between the host and the rig, independent of the wire.

Each message is a frozen dataclass validated at construction; the CAN codec
(:mod:`.can_codec`) and the serial codec (:mod:`.serial_codec`) both translate exactly
these types to and from bytes, so every backend speaks the same vocabulary.

Channel order everywhere: actuator / load cell ``k = 3 * segment + backbone``
(segment 0 at the base, backbone 0..2 as in MODEL.md). Forces are not carried on the
wire: load cells report 12-bit ADC counts and actuators encoder counts; converting to SI
is :mod:`.units`'s job.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from continuum_wrench.errors import OutOfRangeError, ShapeError

__all__ = [
    "ADC_MAX",
    "CHANNELS_PER_SEGMENT",
    "COUNTS_PER_KN_MAX",
    "MAX_SEGMENTS",
    "POSITION_MAX_COUNTS",
    "POSITION_MIN_COUNTS",
    "SEQ_MODULUS",
    "U32_MODULUS",
    "ActuatorFeedback",
    "ActuatorSetpoints",
    "ActuatorState",
    "ActuatorStatus",
    "ChannelStatus",
    "Command",
    "DeviceCommand",
    "DeviceFault",
    "DeviceHeartbeat",
    "DeviceInfo",
    "DeviceState",
    "FaultCode",
    "HostHeartbeat",
    "LoadCellSample",
    "Message",
    "SimClock",
]

#: Backbones (actuators, load cells) per segment.
CHANNELS_PER_SEGMENT = 3
#: Largest segment count the wire formats can address (4-bit segment field on CAN).
MAX_SEGMENTS = 16
#: Largest 12-bit ADC count.
ADC_MAX = 4095
#: Sample sequence counters wrap modulo this.
SEQ_MODULUS = 1 << 16
#: Encoder positions travel as signed 20-bit integers on CAN (the tightest link).
POSITION_MIN_COUNTS = -(1 << 19)
POSITION_MAX_COUNTS = (1 << 19) - 1
#: Heartbeat counters wrap modulo 256.
COUNTER_MODULUS = 256
#: Board ids and lockstep tick counters are unsigned 32-bit on the wire.
U32_MODULUS = 1 << 32
#: Load-cell sensitivity travels in counts per kilonewton, a 20-bit field.
COUNTS_PER_KN_MAX = (1 << 20) - 1


class ChannelStatus(enum.IntFlag):
    """Per-channel status bits of a load-cell sample.

    Bits 0-1 are sent by the A/D board; both set means the board flags the channel as
    faulty. Bit 2 is added on the host (a channel whose counts have not changed for
    ``stuck_window`` samples).
    """

    OK = 0
    SATURATED_LOW = 1
    SATURATED_HIGH = 2
    ADC_FAULT = 3
    STUCK = 4


class DeviceState(enum.IntEnum):
    """State of the controller board as reported in its heartbeat."""

    DISABLED = 0  # sensing, motion off
    ENABLED = 1  # actuators track setpoints
    FAULT = 2  # latched fault, motion off until FAULT_RESET


class ActuatorState(enum.IntEnum):
    """State of one actuator drive."""

    DISABLED = 0
    ENABLED = 1
    FAULT = 2


class FaultCode(enum.IntEnum):
    """Why a device or actuator is in FAULT."""

    NONE = 0
    FOLLOWING_ERROR = 1  # |setpoint - position| above the drive's limit
    HOST_HEARTBEAT_LOST = 2  # the device's watchdog saw no host heartbeat in time
    DRIVER = 3  # motor driver fault (over-current, over-temperature, ...)
    POSITION_LIMIT = 4  # setpoint outside the drive's travel


class Command(enum.IntEnum):
    """Host commands to the board."""

    ENABLE = 1
    DISABLE = 2
    FAULT_RESET = 3


def _check_len(name: str, values: tuple[object, ...]) -> int:
    n = len(values)
    if n == 0 or n % CHANNELS_PER_SEGMENT or n > CHANNELS_PER_SEGMENT * MAX_SEGMENTS:
        raise ShapeError(f"{name} needs 3*n values for 1 <= n <= {MAX_SEGMENTS} segments, got {n}")
    return n


_INT_ONLY = frozenset((int,))


def _check_ints(name: str, values: tuple[int, ...], lo: int, hi: int) -> None:
    if _INT_ONLY.issuperset(map(type, values)) and lo <= min(values) and max(values) <= hi:
        return  # the common case, at C speed; the loop below names the culprit
    for k, v in enumerate(values):
        if not isinstance(v, int):
            raise OutOfRangeError(f"{name}[{k}] must be an int, got {v!r}")
        if v < lo or v > hi:
            raise OutOfRangeError(f"{name}[{k}] = {v} outside [{lo}, {hi}]")


@dataclass(frozen=True, slots=True)
class LoadCellSample:
    """One sample of every load cell: 12-bit counts, sequence number, status bits."""

    seq: int
    counts: tuple[int, ...]
    status: tuple[int, ...]

    def __post_init__(self) -> None:
        if not 0 <= self.seq < SEQ_MODULUS:
            raise OutOfRangeError(f"seq = {self.seq} outside [0, {SEQ_MODULUS - 1}]")
        n = _check_len("counts", self.counts)
        if len(self.status) != n:
            raise ShapeError(f"status has {len(self.status)} entries for {n} channels")
        _check_ints("counts", self.counts, 0, ADC_MAX)
        _check_ints("status", self.status, 0, 3)

    @property
    def n_segments(self) -> int:
        return len(self.counts) // CHANNELS_PER_SEGMENT


def _load_cell_sample_in_range(
    seq: int, counts: tuple[int, ...], status: tuple[int, ...]
) -> LoadCellSample:
    """A LoadCellSample without its checks, for a decoder whose fields cannot hold a value
    out of range (``can_codec``'s load-cell fast path checks that against the DBC once):
    ``seq`` < SEQ_MODULUS, 3n counts in [0, ADC_MAX] and 3n status values in [0, 3]."""
    sample = object.__new__(LoadCellSample)
    object.__setattr__(sample, "seq", seq)
    object.__setattr__(sample, "counts", counts)
    object.__setattr__(sample, "status", status)
    return sample


@dataclass(frozen=True, slots=True)
class _ActuatorPositions:
    """A position of every actuator, in encoder counts (signed 20-bit on the wire).

    The shared body of :class:`ActuatorSetpoints` and :class:`ActuatorFeedback`: the two
    stay distinct types (the codecs and the board tell them apart by type, and a setpoint
    never equals a feedback of the same counts).
    """

    positions_counts: tuple[int, ...]

    def __post_init__(self) -> None:
        _check_len("positions_counts", self.positions_counts)
        _check_ints(
            "positions_counts", self.positions_counts, POSITION_MIN_COUNTS, POSITION_MAX_COUNTS
        )

    @property
    def n_segments(self) -> int:
        return len(self.positions_counts) // CHANNELS_PER_SEGMENT


@dataclass(frozen=True, slots=True)
class ActuatorSetpoints(_ActuatorPositions):
    """Position setpoint of every actuator, in encoder counts."""


@dataclass(frozen=True, slots=True)
class ActuatorFeedback(_ActuatorPositions):
    """Measured position of every actuator, in encoder counts."""


@dataclass(frozen=True, slots=True)
class ActuatorStatus:
    """State and fault code of every actuator."""

    states: tuple[ActuatorState, ...]
    faults: tuple[FaultCode, ...]

    def __post_init__(self) -> None:
        n = _check_len("states", self.states)
        if len(self.faults) != n:
            raise ShapeError(f"faults has {len(self.faults)} entries for {n} actuators")
        try:
            object.__setattr__(self, "states", tuple(ActuatorState(s) for s in self.states))
            object.__setattr__(self, "faults", tuple(FaultCode(f) for f in self.faults))
        except ValueError as exc:
            raise OutOfRangeError(f"unknown actuator state or fault code: {exc}") from exc

    @property
    def n_segments(self) -> int:
        return len(self.states) // CHANNELS_PER_SEGMENT


@dataclass(frozen=True, slots=True)
class DeviceCommand:
    """Enable, disable or fault-reset the board's actuators."""

    command: Command

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "command", Command(self.command))
        except ValueError as exc:
            raise OutOfRangeError(f"unknown command {self.command!r}") from exc


@dataclass(frozen=True, slots=True)
class HostHeartbeat:
    """Host is alive; the board's watchdog disables motion when these stop."""

    counter: int

    def __post_init__(self) -> None:
        if not 0 <= self.counter < COUNTER_MODULUS:
            raise OutOfRangeError(f"heartbeat counter {self.counter} outside [0, 255]")


@dataclass(frozen=True, slots=True)
class DeviceHeartbeat:
    """Board is alive, with its state and latched fault code."""

    counter: int
    state: DeviceState
    fault: FaultCode

    def __post_init__(self) -> None:
        if not 0 <= self.counter < COUNTER_MODULUS:
            raise OutOfRangeError(f"heartbeat counter {self.counter} outside [0, 255]")
        try:
            object.__setattr__(self, "state", DeviceState(self.state))
            object.__setattr__(self, "fault", FaultCode(self.fault))
        except ValueError as exc:
            raise OutOfRangeError(f"unknown device state or fault code: {exc}") from exc


#: ``DeviceFault.actuator`` value meaning "the board itself", not one actuator.
BOARD = 255


@dataclass(frozen=True, slots=True)
class DeviceFault:
    """Emergency message: the board latched a fault (sent once, when it happens)."""

    fault: FaultCode
    actuator: int = BOARD

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "fault", FaultCode(self.fault))
        except ValueError as exc:
            raise OutOfRangeError(f"unknown fault code {self.fault!r}") from exc
        if not 0 <= self.actuator <= BOARD:
            raise OutOfRangeError(f"actuator index {self.actuator} outside [0, 255]")


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """The board's identity and the range of its load cells (sent at start and at 10 Hz).

    ``counts_per_n`` and ``offset_counts`` are the A/D board's nominal sensitivity and
    zero-load count: the host reads them instead of assuming them, and a calibration file
    records them with ``board_id`` (a calibration fitted on another board is refused).
    On the wire the sensitivity is an integer in counts per kilonewton (0.001 count/N).
    """

    board_id: int
    counts_per_n: float
    offset_counts: int

    def __post_init__(self) -> None:
        if not 0 <= self.board_id < U32_MODULUS:
            raise OutOfRangeError(f"board id {self.board_id} outside [0, 2**32 - 1]")
        cpkn = round(float(self.counts_per_n) * 1000.0)
        if not 0 < cpkn <= COUNTS_PER_KN_MAX:
            raise OutOfRangeError(
                f"counts_per_n = {self.counts_per_n} outside (0, {COUNTS_PER_KN_MAX / 1000}]"
            )
        object.__setattr__(self, "counts_per_n", cpkn / 1000.0)
        _check_ints("offset_counts", (self.offset_counts,), 0, ADC_MAX)

    @property
    def counts_per_kn(self) -> int:
        """The sensitivity as it travels on the wire (counts per kilonewton)."""
        return round(self.counts_per_n * 1000.0)


@dataclass(frozen=True, slots=True)
class SimClock:
    """Lockstep time grant (``sim://?clock=virtual``): run the ticks up to ``tick``.

    Sent by the host after each sample it consumed; a simulated board in lockstep runs
    tick k only once it holds a grant >= k, and applies the host messages that came
    before that grant in the tick. A real board ignores the frame. ``tick`` counts modulo
    2**32.
    """

    tick: int

    def __post_init__(self) -> None:
        if not 0 <= self.tick < U32_MODULUS:
            raise OutOfRangeError(f"clock tick {self.tick} outside [0, 2**32 - 1]")


Message = (
    LoadCellSample
    | ActuatorSetpoints
    | ActuatorFeedback
    | ActuatorStatus
    | DeviceCommand
    | HostHeartbeat
    | DeviceHeartbeat
    | DeviceFault
    | DeviceInfo
    | SimClock
)
