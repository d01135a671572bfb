"""CAN codec: logical messages <-> CAN frames, every frame layout taken from the DBC.

The DBC shipped beside this module (``continuum_wrench.dbc``) is the single definition of
the frame layouts. Every message of it is a set of little-endian integer fields, so the
codec reads each field's start bit, length and sign from cantools once (:class:`BitLayout`)
and packs a frame as one integer: about 1.5 us per frame against 7-15 us through cantools'
own encode/decode at 1 kHz x 4 frames. A message with any other kind of signal (big-endian,
scaled, float, nested multiplexing) falls back to cantools; tests/actuation compare the two
on random payloads and values for every message. Frames that carry per-channel data
(load cells, setpoints, feedback, status) go one per segment with a 4-bit ``segment``
field, the DBC's multiplexor: the frame of segment s carries the signals of channels
k = 3s..3s+2, named by k (``counts_4``, ``state_7``), so the same DBC serves any segment
count up to 16; :class:`CanDecoder` assembles the n frames back into one logical message.

Classic CAN (8-byte frames, 1 Mbit/s) is the default. With ``fd=True`` the same frames
are sent as CAN FD frames with bit-rate switching (the data phase at the FD data rate).
Frame ids are offset by ``id_offset`` so that several boards can share one bus.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import cantools
import cantools.database

from continuum_wrench.actuation.messages import (
    ADC_MAX,
    CHANNELS_PER_SEGMENT,
    MAX_SEGMENTS,
    SEQ_MODULUS,
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorStatus,
    DeviceCommand,
    DeviceFault,
    DeviceHeartbeat,
    DeviceInfo,
    HostHeartbeat,
    LoadCellSample,
    Message,
    SimClock,
    _load_cell_sample_in_range,
)
from continuum_wrench.errors import ProtocolError, ShapeError

__all__ = ["DBC_RESOURCE", "BitLayout", "CanCodec", "CanDecoder", "CanFrame", "load_dbc"]

#: Name of the DBC file inside the ``continuum_wrench.actuation`` package.
DBC_RESOURCE = "continuum_wrench.dbc"

# Frame ids as defined in the DBC (before the node offset).
ID_DEVICE_FAULT = 0x080
ID_HOST_COMMAND = 0x0A0
ID_LC_SAMPLE = 0x100
ID_ACT_SETPOINT = 0x200
ID_ACT_FEEDBACK = 0x280
ID_ACT_STATUS = 0x300
ID_HOST_HEARTBEAT = 0x700
ID_DEVICE_HEARTBEAT = 0x701
ID_DEVICE_INFO = 0x702
ID_SIM_CLOCK = 0x703
#: the highest base id of the DBC (the node offset must keep it within 11 bits)
ID_LAST = ID_SIM_CLOCK

# Signal names of the per-segment messages, by channel k (the DBC multiplexes them by
# segment: channel k's signals are present in the frames with segment = k // 3)
_N_CH = CHANNELS_PER_SEGMENT * MAX_SEGMENTS
_STATUS = tuple(f"status_{k}" for k in range(_N_CH))
_COUNTS = tuple(f"counts_{k}" for k in range(_N_CH))
_POSITION = tuple(f"position_{k}" for k in range(_N_CH))
_STATE = tuple(f"state_{k}" for k in range(_N_CH))
_FAULT = tuple(f"fault_{k}" for k in range(_N_CH))


@dataclass(frozen=True, slots=True)
class CanFrame:
    """One CAN frame as it is on the bus (standard 11-bit identifier)."""

    arbitration_id: int
    data: bytes
    is_fd: bool = False

    def __post_init__(self) -> None:
        if not 0 <= self.arbitration_id < 0x800:
            raise ProtocolError(f"arbitration id {self.arbitration_id:#x} is not an 11-bit id")
        limit = 64 if self.is_fd else 8
        if len(self.data) > limit:
            raise ProtocolError(f"{len(self.data)} data bytes exceed {limit} for this frame type")


@functools.cache
def load_dbc() -> cantools.database.can.Database:
    """The package's DBC, parsed once."""
    text = resources.files("continuum_wrench.actuation").joinpath(DBC_RESOURCE).read_text()
    return cantools.database.load_string(text, database_format="dbc", strict=True)


class BitLayout:
    """A DBC message whose signals are all unscaled little-endian integers, as one integer.

    A message may have one multiplexor (the per-segment messages: ``segment M``, each
    channel's signals ``mN``): the fields of a frame are then the multiplexor's, the
    signals without a multiplexer id, and those of the frame's multiplexer value.

    ``decode`` gives the same signal dict as ``cantools`` ``decode(scaling=False,
    decode_choices=False)``; ``encode`` the same bytes as ``encode(scaling=False,
    strict=False, padding=False)``, and the same OverflowError for a value outside its
    field's bit width. A multiplexer value the DBC does not define raises ProtocolError.
    """

    def __init__(self, message: Any) -> None:
        self.name = message.name
        self.length = message.length
        sigs = message.signals
        mux = [sg for sg in sigs if sg.is_multiplexer]

        def fields(keep: Any) -> tuple[tuple[str, int, int, bool, int], ...]:
            return tuple(
                (sg.name, sg.start, sg.length, bool(sg.is_signed), (1 << sg.length) - 1)
                for sg in sigs
                if keep(sg)
            )

        #: the multiplexor's (name, start bit, mask), None for a plain message
        self.mux: tuple[str, int, int] | None = None
        #: fields of each multiplexer value (a plain message: only the key None)
        self.by_mux: dict[int | None, tuple[tuple[str, int, int, bool, int], ...]] = {}
        if not mux:
            self.by_mux[None] = fields(lambda sg: True)
        else:
            m = mux[0]
            self.mux = (m.name, m.start, (1 << m.length) - 1)
            ids = sorted({i for sg in sigs for i in (sg.multiplexer_ids or ())})
            for v in ids:
                self.by_mux[v] = fields(
                    lambda sg, v=v: sg.multiplexer_ids is None or v in sg.multiplexer_ids
                )

    @property
    def fields(self) -> tuple[tuple[str, int, int, bool, int], ...]:
        """(name, start bit, length, signed, mask) of a plain message's fields."""
        return self.by_mux[None]

    def fields_of(self, data: bytes) -> tuple[tuple[str, int, int, bool, int], ...]:
        """The fields a frame with this payload carries."""
        return self._fields(int.from_bytes(data, "little"))

    def _fields(self, raw: int) -> tuple[tuple[str, int, int, bool, int], ...]:
        if self.mux is None:
            return self.by_mux[None]
        name, start, mask = self.mux
        got = self.by_mux.get((raw >> start) & mask)
        if got is None:
            raise ProtocolError(f"{self.name}: {name} = {(raw >> start) & mask} is not defined")
        return got

    @staticmethod
    def supports(message: Any) -> bool:
        muxes = [sg for sg in message.signals if sg.is_multiplexer]
        return len(muxes) <= 1 and all(
            sg.byte_order == "little_endian"
            and not sg.is_float
            and sg.scale == 1
            and sg.offset == 0
            and (sg.multiplexer_ids is None or (muxes and sg.multiplexer_signal == muxes[0].name))
            and not (sg.is_multiplexer and sg.multiplexer_ids is not None)
            for sg in message.signals
        )

    def decode(self, data: bytes) -> dict[str, int]:
        raw = int.from_bytes(data, "little")
        out: dict[str, int] = {}
        for name, start, length, signed, mask in self._fields(raw):
            v = (raw >> start) & mask
            if signed and v >> (length - 1):
                v -= 1 << length
            out[name] = v
        return out

    def encode(self, signals: dict[str, int]) -> bytes:
        if self.mux is None:
            fields = self.by_mux[None]
        else:
            name, _, mask = self.mux
            v = signals[name]
            got = self.by_mux.get(v)
            if got is None:
                if not 0 <= v <= mask:
                    raise OverflowError(f"Unsigned integer value {v} out of range.")
                raise ProtocolError(f"{self.name}: {name} = {v} is not defined")
            fields = got
        raw = 0
        for name, start, length, signed, mask in fields:
            v = signals[name]
            if signed:
                if not -(1 << (length - 1)) <= v < (1 << (length - 1)):
                    raise OverflowError(f"Signed integer value {v} out of range.")
                v &= mask
            elif not 0 <= v <= mask:
                raise OverflowError(f"Unsigned integer value {v} out of range.")
            raw |= v << start
        return raw.to_bytes(self.length, "little")


class CanCodec:
    """Stateless translation between logical messages and CAN frames."""

    def __init__(self, n_segments: int = 3, *, id_offset: int = 0, fd: bool = False) -> None:
        if not 1 <= n_segments <= MAX_SEGMENTS:
            raise ShapeError(f"n_segments = {n_segments} outside [1, {MAX_SEGMENTS}]")
        if not 0 <= id_offset or id_offset + ID_LAST >= 0x800:
            raise ShapeError(f"id_offset {id_offset} puts frame ids outside 11 bits")
        self.n_segments = n_segments
        self.n_channels = CHANNELS_PER_SEGMENT * n_segments
        self.id_offset = id_offset
        self.fd = fd
        db = load_dbc()
        self._by_id = {m.frame_id + id_offset: m for m in db.messages}
        self._m = {m.frame_id: m for m in db.messages}
        #: the integer packing of each message the DBC allows it for (by base id)
        self._layouts = {m.frame_id: BitLayout(m) for m in db.messages if BitLayout.supports(m)}
        self._layouts_by_id = {b + id_offset: lay for b, lay in self._layouts.items()}
        # Range checks only where the DBC range is narrower than the field's bit width, per
        # multiplexer value of the per-segment messages (key None for a plain message)
        self._checks: dict[int, tuple[str | None, dict[int | None, list[tuple[str, int, int]]]]]
        self._checks = {}
        for m in db.messages:
            mux = next((sg.name for sg in m.signals if sg.is_multiplexer), None)
            ids: list[int | None] = sorted(
                {i for sg in m.signals for i in (sg.multiplexer_ids or ())}
            ) or [None]
            per: dict[int | None, list[tuple[str, int, int]]] = {}
            for v in ids:
                checks = []
                for sg in m.signals:
                    if sg.multiplexer_ids is not None and v not in sg.multiplexer_ids:
                        continue
                    lo_bits = -(1 << (sg.length - 1)) if sg.is_signed else 0
                    hi_bits = (1 << (sg.length - 1)) - 1 if sg.is_signed else (1 << sg.length) - 1
                    lo = int(sg.minimum) if sg.minimum is not None else lo_bits
                    hi = int(sg.maximum) if sg.maximum is not None else hi_bits
                    if sg.name == "segment":
                        hi = min(hi, n_segments - 1)
                    if lo > lo_bits or hi < hi_bits:
                        checks.append((sg.name, lo, hi))
                per[v] = checks
            self._checks[m.frame_id + id_offset] = (mux, per)

    # -- encoding -----------------------------------------------------------------------
    def _frame(self, base_id: int, signals: dict[str, int]) -> CanFrame:
        # every field was range-checked when its message was built (messages.py), so the
        # per-signal strict check of cantools (half the encode time) adds nothing; an
        # out-of-range value would still raise (OverflowError), never clip
        layout = self._layouts.get(base_id)
        if layout is not None:
            return CanFrame(base_id + self.id_offset, layout.encode(signals), self.fd)
        data = self._m[base_id].encode(signals, scaling=False, strict=False, padding=False)
        return CanFrame(base_id + self.id_offset, bytes(data), self.fd)

    def _check_n(self, n_segments: int, what: str) -> None:
        if n_segments != self.n_segments:
            raise ShapeError(
                f"{what} has {n_segments} segments, the codec is set up for {self.n_segments}"
            )

    def encode(self, msg: Message) -> list[CanFrame]:
        """The frames that carry ``msg``, in transmission order."""
        if isinstance(msg, LoadCellSample):
            self._check_n(msg.n_segments, "load-cell sample")
            c, st, seq = msg.counts, msg.status, msg.seq
            out = []
            for s in range(self.n_segments):
                sig = {"segment": s, "seq": seq}
                for k in range(CHANNELS_PER_SEGMENT * s, CHANNELS_PER_SEGMENT * (s + 1)):
                    sig[_STATUS[k]] = st[k]
                    sig[_COUNTS[k]] = c[k]
                out.append(self._frame(ID_LC_SAMPLE, sig))
            return out
        if isinstance(msg, ActuatorSetpoints | ActuatorFeedback):
            self._check_n(msg.n_segments, type(msg).__name__)
            base = ID_ACT_SETPOINT if isinstance(msg, ActuatorSetpoints) else ID_ACT_FEEDBACK
            p = msg.positions_counts
            out = []
            for s in range(self.n_segments):
                sig = {"segment": s}
                for k in range(CHANNELS_PER_SEGMENT * s, CHANNELS_PER_SEGMENT * (s + 1)):
                    sig[_POSITION[k]] = p[k]
                out.append(self._frame(base, sig))
            return out
        if isinstance(msg, ActuatorStatus):
            self._check_n(msg.n_segments, "actuator status")
            a, f = msg.states, msg.faults
            out = []
            for s in range(self.n_segments):
                sig = {"segment": s}
                for k in range(CHANNELS_PER_SEGMENT * s, CHANNELS_PER_SEGMENT * (s + 1)):
                    sig[_STATE[k]] = int(a[k])
                    sig[_FAULT[k]] = int(f[k])
                out.append(self._frame(ID_ACT_STATUS, sig))
            return out
        if isinstance(msg, DeviceCommand):
            return [self._frame(ID_HOST_COMMAND, {"command": int(msg.command)})]
        if isinstance(msg, HostHeartbeat):
            return [self._frame(ID_HOST_HEARTBEAT, {"counter": msg.counter})]
        if isinstance(msg, DeviceHeartbeat):
            return [
                self._frame(
                    ID_DEVICE_HEARTBEAT,
                    {"counter": msg.counter, "state": int(msg.state), "fault": int(msg.fault)},
                )
            ]
        if isinstance(msg, DeviceFault):
            return [
                self._frame(ID_DEVICE_FAULT, {"fault": int(msg.fault), "actuator": msg.actuator})
            ]
        if isinstance(msg, DeviceInfo):
            return [
                self._frame(
                    ID_DEVICE_INFO,
                    {
                        "board_id": msg.board_id,
                        "counts_per_kn": msg.counts_per_kn,
                        "offset_counts": msg.offset_counts,
                    },
                )
            ]
        if isinstance(msg, SimClock):
            return [self._frame(ID_SIM_CLOCK, {"tick": msg.tick})]
        raise TypeError(f"not a protocol message: {msg!r}")

    # -- decoding -----------------------------------------------------------------------
    def is_ours(self, arbitration_id: int) -> bool:
        """Whether a frame id belongs to this protocol (others share the bus legitimately)."""
        return arbitration_id in self._by_id

    def decode_frame(self, frame: CanFrame) -> tuple[int, dict[str, int]]:
        """Signals of one frame, with its base id; raises ProtocolError if it does not decode.

        Checks the id, the exact length the DBC defines, and the value ranges (unsigned
        fields are in range by construction; segment and enumerations are checked here).
        """
        m = self._by_id.get(frame.arbitration_id)
        if m is None:
            raise ProtocolError(f"unknown frame id {frame.arbitration_id:#x}")
        if len(frame.data) != m.length:
            raise ProtocolError(
                f"{m.name}: {len(frame.data)} data bytes, the DBC defines {m.length}"
            )
        layout = self._layouts_by_id.get(frame.arbitration_id)
        if layout is not None:
            sig: dict[str, Any] = layout.decode(frame.data)
        else:
            try:
                sig = m.decode(frame.data, decode_choices=False, scaling=False)
            except cantools.database.DecodeError as exc:  # pragma: no cover - length checked
                raise ProtocolError(f"{m.name}: {exc}") from exc
        mux, per = self._checks[frame.arbitration_id]
        for name, lo, hi in per[sig[mux] if mux is not None else None]:
            v = sig[name]
            if v < lo or v > hi:
                raise ProtocolError(f"{m.name}.{name} = {v} outside [{lo}, {hi}]")
        return m.frame_id, sig

    def decode_single(self, frame: CanFrame) -> Message | None:
        """Decode a frame that is a whole message by itself; None for per-segment frames."""
        base, s = self.decode_frame(frame)
        if base == ID_HOST_HEARTBEAT:
            return HostHeartbeat(s["counter"])
        if base == ID_DEVICE_HEARTBEAT:
            return DeviceHeartbeat(s["counter"], s["state"], s["fault"])
        if base == ID_HOST_COMMAND:
            return DeviceCommand(s["command"])
        if base == ID_DEVICE_FAULT:
            return DeviceFault(s["fault"], s["actuator"])
        if base == ID_DEVICE_INFO:
            return DeviceInfo(s["board_id"], s["counts_per_kn"] / 1000.0, s["offset_counts"])
        if base == ID_SIM_CLOCK:
            return SimClock(s["tick"])
        return None


#: a load-cell frame's layout for :meth:`CanDecoder.feed_frame`: (length, segment start,
#: segment mask, seq start, seq mask, per segment ((counts start, mask, status start,
#: mask) per channel))
_LcFields = tuple[int, int, int, int, int, tuple[tuple[tuple[int, int, int, int], ...], ...]]


def _lc_fields(codec: CanCodec) -> _LcFields | None:
    """The shifts of LC_SAMPLE's fields, or None where the general path must decode it:
    a layout that is not plain integers, a signed field, or a range check besides the
    segment's (the fast path checks only that)."""
    layout = codec._layouts.get(ID_LC_SAMPLE)
    if layout is None or layout.mux is None or layout.mux[0] != "segment":
        return None
    _mux, per = codec._checks[ID_LC_SAMPLE + codec.id_offset]
    if any(name != "segment" for checks in per.values() for name, _lo, _hi in checks):
        return None
    seq: tuple[int, int] | None = None
    segments = []
    for s in range(codec.n_segments):
        by_name = {f[0]: f for f in layout.by_mux.get(s, ())}
        if any(f[3] for f in by_name.values()) or "seq" not in by_name:
            return None
        seq = (by_name["seq"][1], by_name["seq"][4])
        chans = []
        for k in range(CHANNELS_PER_SEGMENT * s, CHANNELS_PER_SEGMENT * (s + 1)):
            c, st = by_name.get(_COUNTS[k]), by_name.get(_STATUS[k])
            if c is None or st is None:
                return None
            chans.append((c[1], c[4], st[1], st[4]))
        if len(by_name) != 2 + 2 * CHANNELS_PER_SEGMENT:
            return None  # a field this path would not read
        segments.append(tuple(chans))
    assert seq is not None
    if seq[1] >= SEQ_MODULUS or any(
        cm > ADC_MAX or sm > 3 for chans in segments for _cs, cm, _ss, sm in chans
    ):
        return None  # a field that could hold a value the message refuses
    _name, start, mask = layout.mux
    return (layout.length, start, mask, seq[0], seq[1], tuple(segments))


@dataclass
class _Partial:
    key: int | None = None
    parts: dict[int, dict[str, int]] = field(default_factory=dict)
    orphan: bool = False  # frames of a keyless group whose first frame was lost


@dataclass
class CanDecoderStats:
    """What a :class:`CanDecoder` has seen."""

    frames: int = 0
    messages: int = 0
    foreign: int = 0  # frames with ids outside the protocol (other nodes): ignored
    errors: int = 0  # protocol frames that did not decode: dropped
    incomplete: int = 0  # per-segment groups abandoned because a frame was missing


class CanDecoder:
    """Stateful frame -> message decoder; assembles the per-segment frames.

    :meth:`feed` never raises for bad input: a frame that does not decode is dropped and
    counted in ``stats.errors`` (``last_error`` keeps the reason), a frame of another
    node is counted in ``stats.foreign``. A group (same kind, and for samples the same
    ``seq``) is emitted when all n segments are present; a frame that restarts a group
    (new ``seq`` or a segment seen twice) abandons the partial one (``stats.incomplete``).
    """

    def __init__(self, codec: CanCodec, *, fast_samples: bool = True) -> None:
        """``fast_samples=False``: load-cell frames take the general path too (the
        reference that the fast path is tested against)."""
        self.codec = codec
        self.stats = CanDecoderStats()
        self.last_error: ProtocolError | None = None
        self._partial: dict[int, _Partial] = {
            b: _Partial() for b in (ID_LC_SAMPLE, ID_ACT_SETPOINT, ID_ACT_FEEDBACK, ID_ACT_STATUS)
        }
        self._lc_id = ID_LC_SAMPLE + codec.id_offset
        self._lc = _lc_fields(codec) if fast_samples else None

    @property
    def group_pending(self) -> bool:
        """Whether a load-cell sample's frames have begun to arrive and not all have."""
        return bool(self._partial[ID_LC_SAMPLE].parts)

    def feed(self, frame: CanFrame) -> list[Message]:
        """Messages completed by this frame (zero or one)."""
        return self.feed_frame(frame.arbitration_id, frame.data, frame.is_fd, frame)

    def feed_frame(
        self, arbitration_id: int, data: bytes, is_fd: bool = False, frame: CanFrame | None = None
    ) -> list[Message]:
        """:meth:`feed` of a frame given by its parts (an 11-bit id and its payload).

        A well-formed load-cell frame (the DBC's length, a segment of this codec) is
        unpacked by the shifts of its fields read from the DBC once (``_lc_fields``), without
        a signal dict: the same messages, counters and errors as the general path, which
        takes every other frame. ``frame``: the same frame as a CanFrame, if the caller has it."""
        lc = self._lc
        if arbitration_id == self._lc_id and lc is not None and len(data) == lc[0]:
            raw = int.from_bytes(data, "little")
            seg = (raw >> lc[1]) & lc[2]
            if seg < self.codec.n_segments:
                self.stats.frames += 1
                msg = self._feed_lc(raw, seg, lc)
                if msg is None:
                    return []
                self.stats.messages += 1
                return [msg]
        self.stats.frames += 1
        if not self.codec.is_ours(arbitration_id):
            self.stats.foreign += 1
            return []
        try:
            msg = self._feed(frame or CanFrame(arbitration_id, bytes(data), is_fd))
        except ProtocolError as exc:
            self.stats.errors += 1
            self.last_error = exc
            return []
        if msg is None:
            return []
        self.stats.messages += 1
        return [msg]

    def _feed_lc(self, raw: int, seg: int, lc: _LcFields) -> LoadCellSample | None:
        """One load-cell frame (segment ``seg``, payload ``raw`` as a little-endian int)."""
        p = self._partial[ID_LC_SAMPLE]
        seq = (raw >> lc[3]) & lc[4]
        if p.parts and (seq != p.key or seg in p.parts):
            self.stats.incomplete += 1
            p.parts = {}
        p.key = seq
        p.parts[seg] = raw  # type: ignore[assignment]  # this path's parts are ints
        n = self.codec.n_segments
        if len(p.parts) < n:
            return None
        parts, p.parts = p.parts, {}
        counts: list[int] = []
        status: list[int] = []
        fields = lc[5]
        for s in range(n):
            r: int = parts[s]  # type: ignore[assignment]
            for cs, cm, ss, sm in fields[s]:
                counts.append((r >> cs) & cm)
                status.append((r >> ss) & sm)
        # every field's mask keeps it in its message's range (checked in _lc_fields)
        return _load_cell_sample_in_range(seq, tuple(counts), tuple(status))

    def _feed(self, frame: CanFrame) -> Message | None:
        codec = self.codec
        base, sig = codec.decode_frame(frame)
        single = codec.decode_single(frame) if base >= ID_HOST_HEARTBEAT or base < 0x100 else None
        if single is not None:
            return single
        p = self._partial[base]
        key = sig["seq"] if base == ID_LC_SAMPLE else None
        seg = sig["segment"]
        if key is None:
            # a group without a key (setpoints, feedback, status) is taken only in the order
            # it is sent, segment 0 first: after a lost frame, frames of two messages would
            # otherwise complete one group (A0 A1 | B1 B2 | C0 made one of A, B and C)
            if seg != len(p.parts):
                lost_start = seg != 0
                if p.parts or (lost_start and not p.orphan):
                    self.stats.incomplete += 1  # once per group that cannot complete
                p.parts = {}
                p.orphan = lost_start
                if lost_start:
                    return None
            p.orphan = False
        elif p.parts and (key != p.key or seg in p.parts):
            self.stats.incomplete += 1
            p.parts = {}
        p.key = key
        p.parts[seg] = sig
        if len(p.parts) < codec.n_segments:
            return None
        sig = {}
        for q in p.parts.values():
            sig.update(q)
        p.parts = {}
        n = codec.n_channels
        if base == ID_LC_SAMPLE:
            counts = tuple(sig[name] for name in _COUNTS[:n])
            status = tuple(sig[name] for name in _STATUS[:n])
            return LoadCellSample(key if key is not None else 0, counts, status)
        if base == ID_ACT_STATUS:
            states = tuple(sig[name] for name in _STATE[:n])
            faults = tuple(sig[name] for name in _FAULT[:n])
            return ActuatorStatus(states, faults)
        pos = tuple(sig[name] for name in _POSITION[:n])
        if base == ID_ACT_SETPOINT:
            return ActuatorSetpoints(pos)
        return ActuatorFeedback(pos)
