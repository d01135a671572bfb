"""The simulated rig, independent of the wire: actuators, load cells, watchdog, faults.

:class:`DeviceModel` is driven by its emulator: ``handle(msg, t_ns)`` for every message
from the host and ``tick(t_ns)`` once per sample period; both return the messages the
board sends. It reads no clock and does no I/O, so it is tested directly as well.

Actuators (per channel, SI): the motor tracks its setpoint with a velocity limit and an
acceleration limit (bang-bang profile), the load side follows through a backlash dead
band; ``|setpoint - position| > following_error_max_m`` while enabled latches a
FOLLOWING_ERROR fault, a setpoint outside the travel latches POSITION_LIMIT. Motion is
only enabled by an ENABLE command while no fault is latched; a latched fault (any cause)
keeps motion disabled until FAULT_RESET. The watchdog: while ENABLED, no host heartbeat
for ``host_heartbeat_timeout_s`` latches HOST_HEARTBEAT_LOST.

Load cells: ``counts = rint(offset + gain * force_n + drift * t + noise)`` clipped to
0..4095, with per-channel gain and offset errors and drift rates drawn once from the seed,
Gaussian noise (default 0.5 gram-force), saturation flags at 0 and 4095. The nominal range
is 100 counts/N (+-20 N, about 1 g per count: the Table III configurations need up to 11 N
in a backbone), the same for every command; the board reports it with its id in a
DEVICE_INFO message at its first tick and at 10 Hz, and the host reads it from there.

Time: the plant sees the time since the board's first sample, so scenario times count
from the first sample the host receives, whatever the board's start-up took.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.actuation.messages import (
    ADC_MAX,
    CHANNELS_PER_SEGMENT,
    COUNTS_PER_KN_MAX,
    POSITION_MAX_COUNTS,
    POSITION_MIN_COUNTS,
    SEQ_MODULUS,
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorState,
    ActuatorStatus,
    Command,
    DeviceCommand,
    DeviceFault,
    DeviceHeartbeat,
    DeviceInfo,
    DeviceState,
    FaultCode,
    HostHeartbeat,
    LoadCellSample,
    Message,
)
from continuum_wrench.actuation.units import EncoderScale
from continuum_wrench.constants import GRAM_FORCE_N
from continuum_wrench.errors import BadValueError, ShapeError
from continuum_wrench.sim_backend.devices.faults import FaultPlan
from continuum_wrench.sim_backend.devices.protocol import Plant

__all__ = ["DeviceConfig", "DeviceModel", "to_count"]


@dataclass(frozen=True)
class DeviceConfig:
    """Parameters of the simulated board (defaults: the reference rig)."""

    n_segments: int = 3
    sample_period_s: float = 1e-3
    feedback_every: int = 4  # samples between actuator feedback messages (250 Hz)
    status_every: int = 10  # ... actuator status (100 Hz)
    heartbeat_every: int = 10  # ... device heartbeats (100 Hz)
    info_every: int = 100  # ... board identity and load-cell range (10 Hz)
    host_heartbeat_timeout_s: float = 0.050
    #: the id the board reports (DEVICE_INFO); a calibration records it
    board_id: int = 0x51A0_0001
    # load cells
    counts_per_n: float = 100.0
    offset_counts: float = 2048.0
    noise_n: float = 0.5 * GRAM_FORCE_N
    gain_error_std: float = 0.005  # relative
    offset_error_std_counts: float = 2.0
    drift_std_counts_per_s: float = 0.01
    # actuators
    pitch_m: float = 0.5e-3
    gear_ratio: float = 1.0
    counts_per_rev: float = 4096.0
    velocity_max_m_s: float = 0.05
    acceleration_max_m_s2: float = 5.0
    backlash_m: float = 5e-6
    following_error_max_m: float = 1e-3
    travel_m: float = 0.012
    seed: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_segments <= 16:
            raise BadValueError(f"device.n_segments = {self.n_segments} outside [1, 16]")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise BadValueError(f"device.{f.name} must be finite")
        for name in ("feedback_every", "status_every", "heartbeat_every", "info_every"):
            if getattr(self, name) < 1:
                raise BadValueError(f"device.{name} must be >= 1")
        if self.sample_period_s <= 0:
            raise BadValueError("device.sample_period_s must be positive")

    @property
    def n_channels(self) -> int:
        return CHANNELS_PER_SEGMENT * self.n_segments

    @property
    def encoder(self) -> EncoderScale:
        return EncoderScale(self.n_channels, self.pitch_m, self.gear_ratio, self.counts_per_rev)

    @classmethod
    def from_mapping(
        cls, data: Mapping[str, Any], where: str = "[device]", **overrides: Any
    ) -> DeviceConfig:
        """From a scenario's ``[device]`` table; unknown keys, wrong types and values outside
        the plausible range are rejected by name. ``overrides`` (the URL's ``segments``)
        win; a table ``n_segments`` that disagrees with them would do nothing and is refused.
        """
        if not isinstance(data, Mapping):
            raise BadValueError(f"{where} must be a table, got {type(data).__name__}")
        schema.check_keys(data, where, (), tuple(f.name for f in fields(cls)))
        kw: dict[str, Any] = {}
        for key, value in data.items():
            if key in _DEVICE_INTS:
                lo, hi = _DEVICE_INTS[key]
                if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                    raise BadValueError(
                        f"{where} {key} = {value!r}: must be an integer in [{lo}, {hi}]"
                    )
                kw[key] = value
            else:
                lo, hi, lo_open = _DEVICE_FLOATS[key]
                kw[key] = schema.number(data, key, where, lo=lo, hi=hi, lo_open=lo_open)
        n = overrides.get("n_segments")
        if n is not None and "n_segments" in kw and kw["n_segments"] != n:
            raise BadValueError(
                f"{where} n_segments = {kw['n_segments']} does nothing: the board has {n} "
                "segments (the URL's segments=, or the robot's)"
            )
        try:
            return cls(**{**kw, **overrides})
        except TypeError as exc:
            raise BadValueError(f"{where}: {exc}") from exc


#: [device] integer keys -> (lo, hi)
_DEVICE_INTS: dict[str, tuple[int, int]] = {
    "n_segments": (1, 16),
    "feedback_every": (1, 10_000),
    "status_every": (1, 10_000),
    "heartbeat_every": (1, 10_000),
    "info_every": (1, 100_000),
    "board_id": (0, 2**32 - 1),
    "seed": (0, 2**63 - 1),
}
#: [device] number keys -> (lo, hi, lo_open)
_DEVICE_FLOATS: dict[str, tuple[float, float, bool]] = {
    "sample_period_s": (0.0, 1.0, True),
    "host_heartbeat_timeout_s": (0.0, 3600.0, True),
    # DEVICE_INFO carries it in counts per kN, a 20-bit field
    "counts_per_n": (0.0, COUNTS_PER_KN_MAX / 1000.0, True),
    "offset_counts": (0.0, float(ADC_MAX), False),
    "noise_n": (0.0, 100.0, False),
    "gain_error_std": (0.0, 1.0, False),
    "offset_error_std_counts": (0.0, float(ADC_MAX), False),
    "drift_std_counts_per_s": (0.0, 1e3, False),
    "pitch_m": (0.0, 1.0, True),
    "gear_ratio": (0.0, 1e4, True),
    "counts_per_rev": (0.0, 1e9, True),
    "velocity_max_m_s": (0.0, 10.0, True),
    "acceleration_max_m_s2": (0.0, 1e4, True),
    "backlash_m": (0.0, 0.01, False),
    "following_error_max_m": (0.0, 1.0, True),
    "travel_m": (0.0, 1.0, True),
}


def to_count(x: float) -> int:
    """One A/D reading: ``clip(rint(nan_to_num(x, nan=0)), 0, ADC_MAX)`` on a float, as an
    int (``round`` ties to even, as ``numpy.rint``); NaN reads 0 counts, inf the rails."""
    if x != x:
        return 0
    if x >= ADC_MAX:
        return ADC_MAX
    if x <= 0.0:
        return 0
    return round(x)


@dataclass
class DeviceCounters:
    """What the simulated board did (for tests and the simulator's own report)."""

    ticks: int = 0
    host_messages: int = 0
    ignored_setpoints: int = 0  # setpoints received while motion was not enabled
    watchdog_trips: int = 0
    faults: int = 0
    resets: int = 0


@dataclass
class _Injected:
    stuck: set[int] = field(default_factory=set)
    saturated: set[int] = field(default_factory=set)
    heartbeat_off_until_ns: int = -1
    actuator_fault: tuple[int, FaultCode] | None = None


class DeviceModel:
    """One simulated board: 3n actuators and 3n load cells. Not thread-safe by itself:
    the emulator calls it from its own thread; :meth:`inject` is the thread-safe way in.
    """

    def __init__(self, config: DeviceConfig, plant: Plant, faults: FaultPlan | None = None) -> None:
        self.config = config
        self.plant = plant
        self.faults = faults or FaultPlan()
        n = config.n_channels
        self.faults.check_channels(n)
        self.n = n
        self.encoder = config.encoder
        rng = np.random.default_rng(config.seed)
        self._rng = rng
        self.gain_counts_per_n = config.counts_per_n * (
            1 + config.gain_error_std * rng.standard_normal(n)
        )
        self.offset_counts = (
            config.offset_counts + config.offset_error_std_counts * rng.standard_normal(n)
        )
        self.drift_counts_per_s = config.drift_std_counts_per_s * rng.standard_normal(n)
        self.noise_counts = config.noise_n * config.counts_per_n
        self.counters = DeviceCounters()
        self.state = DeviceState.DISABLED
        self.fault = FaultCode.NONE
        self.actuator_states = [ActuatorState.DISABLED] * n
        self.actuator_faults = [FaultCode.NONE] * n
        self.motor_m = np.zeros(n)
        self.velocity_m_s = np.zeros(n)
        self.load_m = np.zeros(n)
        self.target_m = np.zeros(n)
        self.seq = 0
        self._start_ns: int | None = None
        self._last_host_hb_ns: int | None = None
        self._hb_counter = 0
        self._last_counts: tuple[int, ...] = (int(config.offset_counts),) * n
        self._injected = _Injected()
        self._pending: deque[tuple[str, tuple[Any, ...]]] = deque()
        self._lock = threading.Lock()
        self.injection_log: list[tuple[int, str]] = []  # (first seq affected, what)
        self.last_forces_n = np.zeros(n)
        self.last_sample: LoadCellSample | None = None
        # the motor positions (array object) the load side was last clipped to, and the
        # feedback message of those positions: the motors at rest keep their array (``_move``
        # makes a new one for every step), so neither is computed again
        self._load_follows: np.ndarray | None = None
        self._feedback: tuple[np.ndarray, ActuatorFeedback] | None = None

    # ------------------------------------------------------------------ injection API
    def inject(self, kind: str, *args: Any) -> None:
        """Thread-safe fault injection, effective from the next tick.

        kinds: ``stuck`` (channel), ``saturate`` (channel), ``heartbeat_gap``
        (seconds, inf = missing for good), ``actuator_fault`` (index, FaultCode),
        ``clear`` (stuck and saturated channels back to normal).
        """
        if kind not in {"stuck", "saturate", "heartbeat_gap", "actuator_fault", "clear"}:
            raise ValueError(f"unknown fault kind {kind!r}")
        with self._lock:
            self._pending.append((kind, args))

    def _apply_pending(self, t_ns: int) -> list[Message]:
        out: list[Message] = []
        if not self._pending:  # an injection racing this check is applied on the next tick
            return out
        with self._lock:
            pending = list(self._pending)
            self._pending.clear()
        for kind, args in pending:
            self.injection_log.append((self.seq, kind))
            inj = self._injected
            if kind == "stuck":
                inj.stuck.add(int(args[0]))
            elif kind == "saturate":
                inj.saturated.add(int(args[0]))
            elif kind == "clear":
                inj.stuck.clear()
                inj.saturated.clear()
            elif kind == "heartbeat_gap":
                gap = float(args[0])
                inj.heartbeat_off_until_ns = 2**62 if math.isinf(gap) else t_ns + int(gap * 1e9)
            elif kind == "actuator_fault":
                k, code = int(args[0]), FaultCode(args[1])
                inj.actuator_fault = (k, code)
                out += self._latch(code, k)
        return out

    def _apply_plan(self, t_ns: int) -> None:
        """Time-triggered faults of the FaultPlan (once each)."""
        armed = getattr(self, "_armed", None)
        if armed is None:
            armed = self._armed = {"stuck", "saturate", "heartbeat", "actuator"}
        if not armed:
            return
        plan, start = self.faults, self._start_ns or t_ns
        t = (t_ns - start) / 1e9
        if not plan.stuck_channels:
            armed.discard("stuck")
        if not plan.saturated_channels:
            armed.discard("saturate")
        if plan.heartbeat_gap_at_s is None:
            armed.discard("heartbeat")
        if plan.actuator_fault_at_s is None:
            armed.discard("actuator")
        if "stuck" in armed and plan.stuck_channels and t >= plan.stuck_at_s:
            armed.discard("stuck")
            for c in plan.stuck_channels:
                self.inject("stuck", c)
        if "saturate" in armed and plan.saturated_channels and t >= plan.saturated_at_s:
            armed.discard("saturate")
            for c in plan.saturated_channels:
                self.inject("saturate", c)
        if (
            "heartbeat" in armed
            and plan.heartbeat_gap_at_s is not None
            and t >= plan.heartbeat_gap_at_s
        ):
            armed.discard("heartbeat")
            self.inject("heartbeat_gap", plan.heartbeat_gap_s)
        if (
            "actuator" in armed
            and plan.actuator_fault_at_s is not None
            and t >= plan.actuator_fault_at_s
        ):
            armed.discard("actuator")
            self.inject("actuator_fault", plan.actuator_fault_index, plan.actuator_fault_code)

    # ------------------------------------------------------------------ host messages
    def handle(self, msg: Message, t_ns: int) -> list[Message]:
        """React to one host message; returns immediate replies."""
        self.counters.host_messages += 1
        self._now = t_ns
        if isinstance(msg, HostHeartbeat):
            self._last_host_hb_ns = t_ns
            return []
        if isinstance(msg, DeviceCommand):
            return self._command(msg.command, t_ns)
        if isinstance(msg, ActuatorSetpoints):
            if len(msg.positions_counts) != self.n:
                return []
            if self.state is not DeviceState.ENABLED:
                self.counters.ignored_setpoints += 1
                return []
            target = self.encoder.to_m(msg.positions_counts)
            over = np.abs(target) > self.config.travel_m
            if over.any():
                return self._latch(FaultCode.POSITION_LIMIT, int(np.argmax(over)))
            self.target_m = target
            return []
        return []

    def _host_alive(self, t_ns: int) -> bool:
        last = self._last_host_hb_ns
        return last is not None and t_ns - last <= self.config.host_heartbeat_timeout_s * 1e9

    def _command(self, cmd: Command, t_ns: int) -> list[Message]:
        if cmd is Command.ENABLE:
            if self.state is DeviceState.DISABLED and self._host_alive(t_ns):
                self.state = DeviceState.ENABLED
                self.actuator_states = [ActuatorState.ENABLED] * self.n
                self.target_m = self.motor_m.copy()
                self.velocity_m_s[:] = 0.0
        elif cmd is Command.DISABLE:
            if self.state is DeviceState.ENABLED:
                self._disable()
        elif cmd is Command.FAULT_RESET and self.state is DeviceState.FAULT:
            self.counters.resets += 1
            self._injected.actuator_fault = None
            self.state = DeviceState.DISABLED
            self.fault = FaultCode.NONE
            self.actuator_states = [ActuatorState.DISABLED] * self.n
            self.actuator_faults = [FaultCode.NONE] * self.n
        return [self._heartbeat()]

    def _disable(self) -> None:
        self.state = DeviceState.DISABLED
        self.actuator_states = [ActuatorState.DISABLED] * self.n
        self.velocity_m_s[:] = 0.0
        self.target_m = self.motor_m.copy()

    def _latch(self, code: FaultCode, actuator: int | None) -> list[Message]:
        self.counters.faults += 1
        first = self.state is not DeviceState.FAULT
        self._disable()
        self.state = DeviceState.FAULT
        if first:
            self.fault = code
        if actuator is not None and 0 <= actuator < self.n:
            self.actuator_states[actuator] = ActuatorState.FAULT
            self.actuator_faults[actuator] = code
        out: list[Message] = [DeviceFault(code, 255 if actuator is None else actuator)]
        if self._heartbeat_on(self._now):
            out.append(self._heartbeat())
        return out

    def _heartbeat(self) -> DeviceHeartbeat:
        hb = DeviceHeartbeat(self._hb_counter, self.state, self.fault)
        self._hb_counter = (self._hb_counter + 1) % 256
        return hb

    def _heartbeat_on(self, t_ns: int) -> bool:
        return t_ns >= self._injected.heartbeat_off_until_ns

    # ------------------------------------------------------------------ the sample tick
    _now = 0

    def tick(self, t_ns: int) -> list[Message]:
        """Advance one sample period to ``t_ns``; returns the messages to send."""
        if self._start_ns is None:
            self._start_ns = t_ns
        self._now = t_ns
        self._apply_plan(t_ns)
        out = self._apply_pending(t_ns)
        cfg = self.config
        dt = cfg.sample_period_s
        self.counters.ticks += 1
        # watchdog
        if self.state is DeviceState.ENABLED and not self._host_alive(t_ns):
            self.counters.watchdog_trips += 1
            out += self._latch(FaultCode.HOST_HEARTBEAT_LOST, None)
        # actuators
        if self.state is DeviceState.ENABLED:
            bad = self._move(dt)
            if bad >= 0:
                out += self._latch(FaultCode.FOLLOWING_ERROR, bad)
        motor = self.motor_m
        if motor is not self._load_follows:  # the motors moved (a new array): the backlash
            half = cfg.backlash_m / 2
            # numpy.clip(load, motor - half, motor + half) on floats: the same bits
            self.load_m = np.array(
                [
                    min(max(x, m - half), m + half)
                    for x, m in zip(self.load_m.tolist(), motor.tolist(), strict=True)
                ]
            )
            self._load_follows = motor
        # load cells
        out.append(self._sample(t_ns))
        k = self.counters.ticks
        if k % cfg.feedback_every == 0:
            if self._feedback is None or self._feedback[0] is not motor:
                c = np.rint(motor * self.encoder.counts_per_m).astype(np.int64)
                c = np.clip(c, POSITION_MIN_COUNTS, POSITION_MAX_COUNTS)
                self._feedback = (motor, ActuatorFeedback(tuple(int(v) for v in c)))
            out.append(self._feedback[1])
        if k % cfg.status_every == 0:
            out.append(ActuatorStatus(tuple(self.actuator_states), tuple(self.actuator_faults)))
        if k % cfg.heartbeat_every == 0 and self._heartbeat_on(t_ns):
            out.append(self._heartbeat())
        if k == 1 or k % cfg.info_every == 0:
            out.append(self.info())
        return out

    def info(self) -> DeviceInfo:
        """The board's identity and nominal load-cell range, as it reports them."""
        cfg = self.config
        return DeviceInfo(cfg.board_id, cfg.counts_per_n, round(cfg.offset_counts))

    def skip(self, ticks: int) -> None:
        """Ticks the board could not keep (a stall beyond its catch-up): their samples are
        lost, so the sequence jumps and the host counts the gap."""
        self.seq = (self.seq + ticks) % SEQ_MODULUS

    def restart_sequence(self) -> list[Message]:
        """Lockstep, a new host: its count of ticks starts at 0, and so do the samples'
        sequence numbers (the board's time goes on). A board left ENABLED by the host
        before has lost that host (its time stood still meanwhile, so its watchdog could
        not see it): HOST_HEARTBEAT_LOST is latched, as a real board would have."""
        self.seq = 0
        if self.state is DeviceState.ENABLED:
            self.counters.watchdog_trips += 1
            return self._latch(FaultCode.HOST_HEARTBEAT_LOST, None)
        return []

    def note_host_alive(self, t_ns: int) -> None:
        """Lockstep: a time grant proves the host alive, as a heartbeat does."""
        self._last_host_hb_ns = t_ns

    def _move(self, dt: float) -> int:
        """One step of a discrete bang-bang profile: |v| <= v_max, |dv| <= a_max dt; returns
        the first channel whose following error |target - position| then exceeds
        ``following_error_max_m``, or -1.

        The braking speed is the largest v from which decelerating by a_max dt per step
        stops within the remaining distance e: v = a dt (sqrt(2|e|/(a dt^2) + 1/4) - 1/2).
        The last step snaps onto the target, stopping from at most 2 a dt. On Python floats
        per channel: the IEEE operations numpy would do on the arrays, in the same order
        (the board's digest in benchmarks/bench_board.py is unchanged), without a dozen
        numpy calls on 3n values a tick.
        """
        if not self.velocity_m_s.any() and np.array_equal(self.target_m, self.motor_m):
            return -1  # at rest on the target: the step below would change nothing
        cfg = self.config
        vmax, amax = cfg.velocity_max_m_s, cfg.acceleration_max_m_s2
        adt = amax * dt
        adt_dt = adt * dt
        stop = adt * (1 + 1e-9)
        err_max = cfg.following_error_max_m
        motor: list[float] = []
        velocity: list[float] = []
        bad = -1
        for i, (tgt, m, v) in enumerate(
            zip(
                self.target_m.tolist(),
                self.motor_m.tolist(),
                self.velocity_m_s.tolist(),
                strict=True,
            )
        ):
            e = tgt - m
            ae = abs(e)
            v_brake = adt * (math.sqrt(2 * ae / adt_dt + 0.25) - 0.5)
            sign = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
            v_des = sign * min(vmax, v_brake)
            v = v + min(max(v_des - v, -adt), adt)
            step = v * dt
            if ae <= abs(step) and abs(v) <= stop:
                m, v = tgt, 0.0
            else:
                m = m + step
            motor.append(m)
            velocity.append(v)
            if bad < 0 and abs(tgt - m) > err_max:
                bad = i
        self.motor_m = np.array(motor)
        self.velocity_m_s = np.array(velocity)
        return bad

    def _sample(self, t_ns: int) -> LoadCellSample:
        start = self._start_ns if self._start_ns is not None else t_ns
        # plant time counts from the first sample (scenario times are relative to it)
        forces = np.asarray(self.plant.forces_n(t_ns - start, self.load_m.copy()), dtype=float)
        if forces.shape != (self.n,):
            raise ShapeError(f"plant returned forces of shape {forces.shape}, expected ({self.n},)")
        self.last_forces_n = forces
        t = (t_ns - (self._start_ns or t_ns)) / 1e9
        # offset + gain f + drift t + noise, rounded to the nearest count (ties to even, as
        # numpy.rint) and clipped to the 12 bits: on Python floats, the same IEEE operations
        # in the same order as the arrays would do them, cheaper than a dozen numpy calls on
        # 3n values (tests/sim_devices/test_board_tick.py, bench_board's digest)
        nc = self.noise_counts
        counts = [
            to_count(o + g * f + d * t + nc * z)
            for o, g, f, d, z in zip(
                self.offset_counts.tolist(),
                self.gain_counts_per_n.tolist(),
                forces.tolist(),
                self.drift_counts_per_s.tolist(),
                self._rng.standard_normal(self.n).tolist(),
                strict=True,
            )
        ]
        inj = self._injected
        for c in inj.stuck:
            if 0 <= c < self.n:
                counts[c] = self._last_counts[c]
        for c in inj.saturated:
            if 0 <= c < self.n:
                counts[c] = ADC_MAX
        values = tuple(counts)
        self._last_counts = values
        status = tuple(1 if c == 0 else 2 if c == ADC_MAX else 0 for c in values)
        s = LoadCellSample(self.seq, values, status)
        self.seq = (self.seq + 1) % SEQ_MODULUS
        self.last_sample = s
        return s

    # ------------------------------------------------------------------ truth
    def expected_counts(self, forces_n: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """Noise-free (unrounded) counts this board reads for ``forces_n`` at time t_s."""
        return (
            self.offset_counts + self.gain_counts_per_n * forces_n + self.drift_counts_per_s * t_s
        )

    def truth(self) -> dict[str, Any]:
        """Ground truth: actuator positions, forces, state, and the plant's own truth."""
        out: dict[str, Any] = {
            "motor_m": self.motor_m.copy(),
            "load_side_m": self.load_m.copy(),
            "forces_n": self.last_forces_n.copy(),
            "state": self.state,
            "fault": self.fault,
            "seq": self.seq,
        }
        plant_truth = getattr(self.plant, "truth", None)
        if callable(plant_truth):
            out["plant"] = plant_truth()
        return out
