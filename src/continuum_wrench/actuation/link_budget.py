"""Link budget: will this configuration fit the link? Worst case, refused above 70 %.

CAN frame time with worst-case bit stuffing (standard 11-bit identifier):

- Classic CAN: the 34 + 8 s bits from SOF to the end of the CRC are stuffable; worst case
  adds ``floor((34 + 8 s - 1) / 4)`` stuff bits; then 13 fixed bits (CRC delimiter, ACK
  slot and delimiter, 7 EOF, 3 intermission). 8 data bytes: 135 bits.
- CAN FD: arbitration phase (SOF, 11-bit id, RRS, IDE, FDF, res, BRS: 17 bits, plus
  ``floor(16 / 4)`` = 4 stuff bits) and the 13-bit tail at the nominal rate; data phase
  (ESI, DLC, data: ``5 + 8 s`` bits with ``floor((5 + 8 s) / 4)`` stuff bits, stuff count
  4 + 1 fixed stuff bit, CRC-17 (s <= 16) or CRC-21 with a fixed stuff bit every 4 bits)
  at the data rate when bit-rate switching is on. ``s`` is rounded up to a valid FD length.

Serial: 10 bits per byte (8N1); a frame of payload s is ``2 + s + 2`` bytes, COBS adds
``1 + floor((4 + s) / 254)`` and the delimiter 1. Full duplex: each direction is checked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from continuum_wrench.errors import LinkBudgetError, ShapeError

__all__ = [
    "MAX_LOAD",
    "LinkBudget",
    "LinkRates",
    "Stream",
    "can_budget",
    "can_frame_bits",
    "can_frame_time_s",
    "check_budget",
    "serial_budget",
    "serial_frame_bytes",
]

#: A configuration above this fraction of a link's capacity is refused.
MAX_LOAD = 0.70

_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _fd_length(n: int) -> int:
    for v in _FD_LENGTHS:
        if v >= n:
            return v
    raise ShapeError(f"{n} bytes exceed a 64-byte CAN FD frame")


def can_frame_bits(payload_bytes: int, *, fd: bool = False) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of one standard-id frame."""
    if fd:
        s = _fd_length(payload_bytes)
        arb = 17 + 4 + 13
        data_field = 5 + 8 * s
        crc = 17 if s <= 16 else 21
        data = data_field + data_field // 4 + 5 + crc + math.ceil(crc / 4)
        return arb, data
    if not 0 <= payload_bytes <= 8:
        raise ShapeError(f"{payload_bytes} bytes exceed a classic CAN frame")
    stuffable = 34 + 8 * payload_bytes
    return stuffable + (stuffable - 1) // 4 + 13, 0


def can_frame_time_s(
    payload_bytes: int,
    *,
    bitrate: float = 1e6,
    fd: bool = False,
    data_bitrate: float | None = None,
) -> float:
    """Worst-case time on the bus of one frame, seconds (FD without BRS if no data rate)."""
    nominal, data = can_frame_bits(payload_bytes, fd=fd)
    return nominal / bitrate + data / (data_bitrate or bitrate)


def serial_frame_bytes(payload_bytes: int) -> int:
    """Bytes on the wire for one serial frame with this payload (worst-case COBS)."""
    raw = 2 + payload_bytes + 2
    return raw + 1 + raw // 254 + 1


@dataclass(frozen=True)
class Stream:
    """A periodic message on a link: ``frames`` frames of ``payload_bytes`` at ``rate_hz``."""

    name: str
    rate_hz: float
    payload_bytes: int
    frames: int = 1
    to_device: bool = False


@dataclass(frozen=True)
class LinkRates:
    """How often each message flows; the inputs of the budget."""

    n_segments: int = 3
    sample_rate_hz: float = 1000.0
    setpoint_rate_hz: float = 250.0
    feedback_rate_hz: float = 250.0
    status_rate_hz: float = 100.0
    heartbeat_rate_hz: float = 100.0  # each direction

    def __post_init__(self) -> None:
        for name in (
            "sample_rate_hz",
            "setpoint_rate_hz",
            "feedback_rate_hz",
            "status_rate_hz",
            "heartbeat_rate_hz",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ShapeError(f"{name} must be finite and >= 0, got {v}")
        if self.n_segments < 1:
            raise ShapeError(f"n_segments must be >= 1, got {self.n_segments}")

    def can_streams(self) -> list[Stream]:
        """Per-segment frames of the DBC (docs/protocol.md)."""
        n = self.n_segments
        return [
            Stream("LC_SAMPLE", self.sample_rate_hz, 8, n),
            Stream("ACT_SETPOINT", self.setpoint_rate_hz, 8, n, to_device=True),
            Stream("ACT_FEEDBACK", self.feedback_rate_hz, 8, n),
            Stream("ACT_STATUS", self.status_rate_hz, 5, n),
            Stream("HOST_HEARTBEAT", self.heartbeat_rate_hz, 1, 1, to_device=True),
            Stream("DEVICE_HEARTBEAT", self.heartbeat_rate_hz, 3, 1),
        ]

    def serial_streams(self) -> list[Stream]:
        """Whole-robot frames of the serial protocol (docs/protocol.md)."""
        c = 3 * self.n_segments
        return [
            Stream("LOAD_CELL_SAMPLE", self.sample_rate_hz, 3 + 3 * c),
            Stream("ACTUATOR_SETPOINTS", self.setpoint_rate_hz, 1 + 4 * c, to_device=True),
            Stream("ACTUATOR_FEEDBACK", self.feedback_rate_hz, 1 + 4 * c),
            Stream("ACTUATOR_STATUS", self.status_rate_hz, 1 + 2 * c),
            Stream("HOST_HEARTBEAT", self.heartbeat_rate_hz, 1, to_device=True),
            Stream("DEVICE_HEARTBEAT", self.heartbeat_rate_hz, 3),
        ]


@dataclass(frozen=True)
class LinkBudget:
    """The computed load of a link (fraction of capacity, worst case)."""

    link: str
    load: float
    capacity: str
    per_stream: dict[str, float] = field(default_factory=dict)

    def describe(self) -> str:
        parts = ", ".join(f"{k} {v:.1%}" for k, v in self.per_stream.items() if v)
        return f"{self.link} at {self.capacity}: {self.load:.1%} worst case ({parts})"


def can_budget(
    streams: LinkRates | Sequence[Stream],
    *,
    bitrate: float = 1e6,
    fd: bool = False,
    data_bitrate: float | None = None,
) -> LinkBudget:
    """CAN bus load (one shared bus: both directions add up)."""
    ss = streams.can_streams() if isinstance(streams, LinkRates) else list(streams)
    per: dict[str, float] = {}
    for s in ss:
        t = can_frame_time_s(s.payload_bytes, bitrate=bitrate, fd=fd, data_bitrate=data_bitrate)
        per[s.name] = per.get(s.name, 0.0) + s.rate_hz * s.frames * t
    cap = f"{bitrate / 1e6:g} Mbit/s"
    if fd:
        cap = f"CAN FD {bitrate / 1e6:g}/{(data_bitrate or bitrate) / 1e6:g} Mbit/s"
    return LinkBudget("CAN", sum(per.values()), cap, per)


def serial_budget(streams: LinkRates | Sequence[Stream], *, baud: float) -> LinkBudget:
    """Serial load at ``baud`` (8N1): the busier of the two directions."""
    if not (math.isfinite(baud) and baud > 0):
        raise ShapeError(f"baud must be positive, got {baud}")
    ss = streams.serial_streams() if isinstance(streams, LinkRates) else list(streams)
    per: dict[str, float] = {}
    up = down = 0.0
    for s in ss:
        load = s.rate_hz * s.frames * serial_frame_bytes(s.payload_bytes) * 10 / baud
        per[s.name] = per.get(s.name, 0.0) + load
        if s.to_device:
            down += load
        else:
            up += load
    return LinkBudget("serial", max(up, down), f"{baud:g} baud", per)


def check_budget(budget: LinkBudget, max_load: float = MAX_LOAD) -> LinkBudget:
    """Return ``budget`` if it is within ``max_load``; else raise LinkBudgetError."""
    if budget.load > max_load:
        raise LinkBudgetError(
            f"configuration refused: {budget.describe()} exceeds the {max_load:.0%} limit; "
            "lower the rates, use CAN FD, or a faster link"
        )
    return budget
