"""The async Backend interface: one fat public base, narrow raw-I/O hooks per driver.

The base does everything that must be the same for every link: lifecycle state (a pure
transition table, :mod:`.lifecycle`), the link-budget check, validation and command
limits, timeouts, stamping (once, with the injected clock, when a sample is complete),
sequence-gap and stuck-channel detection, host-heartbeat sending, device-heartbeat
watching and fault latching. A driver implements only:

- ``_open_link()`` / ``_close_link()``: acquire / release the port or bus;
- ``_send(msg)``: encode one logical message and write it;
- ``_receive(timeout_s)``: wait up to ``timeout_s`` for bytes/frames and return the
  decoded messages (``[]`` on timeout; raise DisconnectedError when the link is gone);
- ``_decoder_errors()``: the codec's drop counters; ``_budget()``: the link's load;
- ``_drain_receive()`` (optional): deliver at once what the receive side holds unread.

A simulated board can run on a virtual clock (``sim://?clock=virtual``): the driver calls
:meth:`Backend._use_lockstep` and the base then grants the board its ticks (SIM_CLOCK
messages, over the same codec and bus) as the samples are consumed, keeping it
``LOCKSTEP_WINDOW`` ticks ahead of the reader; the host's clock is then the time of the
last sample read, and every timeout that waits for the board counts in board ticks.

Faults are reported in stream order: the read after the last good sample raises the
typed error (DeviceFaultError, HeartbeatTimeoutError, DisconnectedError) once; reading
then goes on (sensing is allowed in FAULT) except after a disconnect. Motion stays
disabled until :meth:`Backend.reset_fault` succeeds and :meth:`Backend.enable` is called.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from continuum_wrench.actuation.lifecycle import Event, LifecycleState, next_state
from continuum_wrench.actuation.limits import CommandLimits, MotionState, check_setpoints
from continuum_wrench.actuation.link_budget import LinkBudget, LinkRates, check_budget
from continuum_wrench.actuation.messages import (
    ADC_MAX,
    CHANNELS_PER_SEGMENT,
    SEQ_MODULUS,
    U32_MODULUS,
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorState,
    ActuatorStatus,
    ChannelStatus,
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
    SimClock,
)
from continuum_wrench.actuation.units import Calibration, LoadCellCalibration
from continuum_wrench.errors import (
    BackendError,
    BackendStateError,
    BackendUnavailableError,
    BadValueError,
    DeviceFaultError,
    DisconnectedError,
    HeartbeatTimeoutError,
    ShapeError,
)

__all__ = [
    "SIM_CLOCKS",
    "Backend",
    "BackendConfig",
    "DeviceStatus",
    "LinkStats",
    "Lockstep",
    "Sample",
    "Simulated",
    "SimulatorControl",
    "simulator_of",
]


#: the clocks a host can run a board on (``Backend.use_clock``; URL key ``clock``)
SIM_CLOCKS = ("real", "virtual", "paced")


@runtime_checkable
class SimulatorControl(Protocol):
    """What a simulated rig offers beside the wire: its ground truth and its loads."""

    def truth(self) -> Mapping[str, Any] | None:
        """The plant's truth (``wrench``, ``psi``, ...), None before its first tick."""
        ...

    def set_loads(self, tables: Sequence[Mapping[str, Any]]) -> None:
        """Replace the external loads now (scenario ``[[load]]`` tables)."""
        ...


@runtime_checkable
class Simulated(Protocol):
    """The optional protocol of a backend whose devices are simulated (``sim://``)."""

    @property
    def simulator(self) -> SimulatorControl: ...


def simulator_of(backend: object) -> SimulatorControl | None:
    """The backend's simulator when it implements :class:`Simulated`, else None (hardware)."""
    return backend.simulator if isinstance(backend, Simulated) else None


ClockNs = Callable[[], int]
#: a link's receive stamp older than this, or in the future, is not taken as the sample's
WIRE_STAMP_WINDOW_NS = 1_000_000_000
#: lockstep: ticks the board may run ahead of the last sample read (the pipeline depth).
#: Grants go out when the board is half a window ahead, so a setpoint computed from sample
#: k acts between tick k + 1 + LOCKSTEP_WINDOW / 2 and k + LOCKSTEP_WINDOW, on a tick that
#: depends on k alone (never on the machine's load). 16: a grant every 8 ticks (half the
#: round trips, and board wake-ups, of 8) while a host message still acts within 16 ticks
#: (a window of 64 made a setpoint or a fault reset lag its sample by up to 64 ticks, past
#: the 20 samples that callers and tests allow for it)
LOCKSTEP_WINDOW = 16
#: the window on the paced clock (live use): a setpoint acts within 8 ms of board time
PACED_LOCKSTEP_WINDOW = 8
#: lockstep: wall time a read waits for a sample before it grants one more tick (the
#: granted ticks ran but a sample was lost); a board silent for longer is a fault
LOCKSTEP_REGRANT_S = 1.0
LOCKSTEP_SAMPLE_TIMEOUT_S = 30.0
#: how long open() waits for the board's DEVICE_INFO after its first heartbeat (it comes at
#: 10 Hz): the host needs it for the board's range and to check a calibration file's board;
#: a board without it keeps the calibration's (nominal) range, and the check only warns
DEVICE_INFO_WAIT_S = 0.25
# ChannelStatus bits as plain ints for the per-sample loop (an IntFlag operation is a
# Python call each); the values are the flags' own, the wire format is unchanged
_LOW = int(ChannelStatus.SATURATED_LOW)
_HIGH = int(ChannelStatus.SATURATED_HIGH)
_RAIL = int(ChannelStatus.SATURATED_LOW | ChannelStatus.SATURATED_HIGH)  # either bit
_STUCK = int(ChannelStatus.STUCK)


@dataclass(frozen=True)
class BackendConfig:
    """Host-side settings common to every backend (SI units, seconds)."""

    n_segments: int = 3
    calibration: Calibration | None = None  # None: Calibration.default(n_segments)
    limits: CommandLimits | None = None  # None: +-10 mm, 20 mm/s, 2 m/s^2 per actuator
    rates: LinkRates | None = None  # None: LinkRates(n_segments) defaults
    host_heartbeat_period_s: float = 0.010
    device_heartbeat_timeout_s: float = 0.050
    sample_timeout_s: float = 0.100
    command_timeout_s: float = 0.500
    connect_timeout_s: float = 1.0
    #: identical counts for this many samples -> STUCK. A live channel repeats its count
    #: for a while when its noise is under one count: the simulated bench board (100
    #: counts/N, 0.5 gf noise: 0.57 counts std) showed runs of 27 in 10 s, so 25 cried
    #: wolf; 250 (0.25 s at 1 kHz) is below 1e-20 per sample for noise of 0.3 counts or more
    stuck_window: int = 250
    queue_size: int = 4096
    poll_s: float = 0.005  # how often the receiver checks the heartbeat age when idle
    #: take the load cells' gain and offset from the board's DEVICE_INFO at open (its
    #: nominal range) instead of the calibration's; None: when no calibration is given
    board_range: bool | None = None

    def __post_init__(self) -> None:
        n = self.n_segments
        if not 1 <= n <= 16:
            raise ShapeError(f"n_segments = {n} outside [1, 16]")
        if self.board_range is None:
            object.__setattr__(self, "board_range", self.calibration is None)
        cal = self.calibration or Calibration.default(n)
        if cal.n_channels != CHANNELS_PER_SEGMENT * n:
            raise ShapeError(f"calibration has {cal.n_channels} channels for {n} segments")
        object.__setattr__(self, "calibration", cal)
        lim = self.limits or CommandLimits.symmetric(CHANNELS_PER_SEGMENT * n)
        if lim.n_channels != CHANNELS_PER_SEGMENT * n:
            raise ShapeError(f"limits have {lim.n_channels} channels for {n} segments")
        object.__setattr__(self, "limits", lim)
        rates = self.rates or LinkRates(n_segments=n)
        if rates.n_segments != n:
            raise ShapeError(f"rates are for {rates.n_segments} segments, config for {n}")
        object.__setattr__(self, "rates", rates)
        if self.stuck_window < 2:
            raise ShapeError("stuck_window must be >= 2")


@dataclass(frozen=True, slots=True, eq=False)
class Sample:
    """One load-cell sample as the host sees it: stamped, converted, flagged."""

    stamp_ns: int  # host monotonic clock when the sample was complete
    seq: int
    counts: np.ndarray  # (3n,) int, 0..4095
    forces_n: np.ndarray  # (3n,) float, tau positive in compression
    status: np.ndarray  # (3n,) uint8, ChannelStatus bits (board bits + host STUCK)
    lost: int  # samples missing in the sequence just before this one
    #: indices of the channels with an ADC fault (at 0 / 4095 counts, or flagged by the board)
    saturated_channels: tuple[int, ...]
    #: the actuator positions the host knew when the sample arrived (None before the first
    #: feedback): a loop that runs behind pairs each sample with its own positions
    positions_m: tuple[float, ...] | None = None
    #: host monotonic clock when the sample's last frame reached this host (the link's
    #: receive timestamp: the kernel's for a CAN socket), None if the link cannot tell.
    #: ``stamp_ns`` - ``wire_ns`` is the time the sample waited before the host read it
    wire_ns: int | None = None
    #: indices of the channels flagged STUCK (``stuck_window`` equal counts) and not at an
    #: ADC rail (a saturated channel is constant by nature: ``saturated_channels``)
    stuck_channels: tuple[int, ...] = ()

    @property
    def saturated(self) -> np.ndarray:
        """Channels at 0 or 4095 counts (board flag or value)."""
        return (self.status & ChannelStatus.ADC_FAULT) != 0

    @property
    def stuck(self) -> np.ndarray:
        return (self.status & ChannelStatus.STUCK) != 0


@dataclass
class LinkStats:
    """Counters of the host side of a link (all monotonic while open)."""

    samples: int = 0
    gaps: int = 0  # places where the sequence jumped
    lost_samples: int = 0  # samples missing in total
    framing_errors: int = 0
    checksum_errors: int = 0
    protocol_errors: int = 0
    incomplete: int = 0  # CAN: per-segment groups abandoned
    foreign_frames: int = 0  # CAN: frames of other nodes
    queue_overruns: int = 0  # samples dropped because nobody read them (also in gaps)
    heartbeat_timeouts: int = 0
    device_faults: int = 0
    late_heartbeats: int = 0  # device heartbeats later than half the timeout
    setpoints_sent: int = 0
    setpoints_skipped: int = 0  # written faster than the configured setpoint rate

    @property
    def frame_errors(self) -> int:
        """Frames dropped for damage (framing + CRC + protocol)."""
        return self.framing_errors + self.checksum_errors + self.protocol_errors


@dataclass(frozen=True)
class DeviceStatus:
    """What the host last heard from the board."""

    state: DeviceState | None = None  # None: no heartbeat yet
    fault: FaultCode = FaultCode.NONE
    heartbeat_ns: int | None = None
    actuator_states: tuple[ActuatorState, ...] = ()
    actuator_faults: tuple[FaultCode, ...] = ()
    positions_counts: tuple[int, ...] = ()
    positions_m: tuple[float, ...] = ()
    feedback_ns: int | None = None
    last_fault: DeviceFault | None = None


def _status_with(d: DeviceStatus, **changes: Any) -> DeviceStatus:
    """``dataclasses.replace(d, **changes)`` for the messages that come hundreds of times a
    second (feedback, status, heartbeat): a copy of the instance dict, no field-by-field
    init (DeviceStatus has no __post_init__ and no slots; its names are checked here)."""
    new = object.__new__(DeviceStatus)
    fields = new.__dict__
    fields.update(d.__dict__)
    if not fields.keys() >= changes.keys():
        raise TypeError(f"DeviceStatus has no field(s) {sorted(set(changes) - set(fields))}")
    fields.update(changes)
    return new


class Lockstep:
    """Host side of a board on a virtual clock (module doc): what was granted, received
    and read, in board ticks (unwrapped from the 16-bit sample sequence)."""

    def __init__(self, period_s: float, window: int = LOCKSTEP_WINDOW, paced: bool = False) -> None:
        if window < 1:
            raise ShapeError("the lockstep window must be >= 1 tick")
        self.period_ns = round(period_s * 1e9)
        self.window = window
        #: never faster than real time (a real-time factor of at most 1, as Gazebo's
        #: ``real_time_factor``): for live use, where a person watches or teleoperates;
        #: slower when the machine is busy, without a fault
        self.paced = paced
        self.wall0_ns: int | None = None  # wall time of the first grant (paced)
        #: host clock origin: tick 0's time (a monotonic reading, so stamps look alike)
        self.origin_ns = time.monotonic_ns()
        self.granted = -1  # highest tick granted
        self.received = -1  # tick of the newest sample received
        self.read = -1  # tick of the newest sample read (the host's "now")
        self.regrants = 0  # ticks granted after a read waited LOCKSTEP_REGRANT_S
        self._last_seq: int | None = None

    def clock_ns(self) -> int:
        """The host's time: that of the last sample read (tick 0 before any)."""
        return self.origin_ns + max(self.read, 0) * self.period_ns

    def receive(self, seq: int) -> int:
        """Account for a received sample; returns its stamp (its tick's time)."""
        if self._last_seq is None:
            self.received = seq
        else:
            self.received += (seq - self._last_seq) % SEQ_MODULUS
        self._last_seq = seq
        return self.origin_ns + self.received * self.period_ns

    def tick_of(self, stamp_ns: int) -> int:
        return (stamp_ns - self.origin_ns) // self.period_ns


#: the host heartbeat goes out on the first message batch after its period, and at the
#: latest after this many periods (the board's watchdog allows 5: 50 ms at 10 ms)
HEARTBEAT_LATEST_PERIODS = 1.5


def _set_none(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class Backend(abc.ABC):
    """Async backend: open/close, read samples, write setpoints, enable/disable/reset."""

    #: Human-readable link description, set by drivers (e.g. the URL).
    url: str = ""

    def __init__(
        self, config: BackendConfig | None = None, *, clock_ns: ClockNs = time.monotonic_ns
    ) -> None:
        self.config = config or BackendConfig()
        self.calibration: Calibration = self.config.calibration  # type: ignore[assignment]
        self._clock = clock_ns
        #: the virtual clock's bookkeeping when the board runs in lockstep, else None
        self.lockstep: Lockstep | None = None
        self._state = LifecycleState.CLOSED
        self.stats = LinkStats()
        self._decoder_seen: dict[str, int] | None = None  # last synced into stats
        self.device = DeviceStatus()
        self._n = CHANNELS_PER_SEGMENT * self.config.n_segments
        self._wire_ns: int | None = None  # set by _deliver for the sample being handled
        #: (due, future) of the heartbeat task's wait (``_wait_heartbeat_slot``), or None
        self._hb_slot: tuple[float, asyncio.Future[None]] | None = None
        #: what the read_sample calls waiting on an empty queue await (set when an item is
        #: queued, or by their timer)
        self._reader_wakes: list[asyncio.Future[None]] = []
        self._reset_stream()

    def _reset_stream(self) -> None:
        self._queue: asyncio.Queue[Sample | BackendError] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._last_seq: int | None = None
        self._last_counts: tuple[int, ...] = (-1,) * self._n
        self._run = [0] * self._n
        self._disconnected: DisconnectedError | None = None
        self._hb_missing = False
        self._samples_since_hb = 0
        self._heartbeats = 0  # device heartbeats handled since open (reset_fault waits on it)
        rates = self.config.rates
        assert rates is not None
        #: the device-heartbeat watch's limit, in samples (the board's clock)
        self._hb_limit = math.ceil(self.config.device_heartbeat_timeout_s * rates.sample_rate_hz)
        self._overflow = 0
        self._opened_ns = 0
        self._device_changed: asyncio.Event | None = None
        self._hb_suspended_until = 0.0
        self._hb_counter = 0  # the next HOST_HEARTBEAT's counter
        self._motion: MotionState | None = None
        self._last_cmd_ns = 0
        self._sent_any = False
        #: the board's identity and load-cell range (DEVICE_INFO), None until it reports
        self.device_info: DeviceInfo | None = None
        #: on a virtual clock, the board tick at which the reported device state last
        #: changed (None before, and on a real clock): the receive side runs ahead of the
        #: samples' reader by as many ticks as the machine's load allows, this tick does not
        self.device_state_tick: int | None = None

    # ---------------------------------------------------------------- clock
    def _use_lockstep(self, window: int | None = None, paced: bool = False) -> None:
        """Drivers of a board on a virtual clock call this before open (module doc);
        ``paced``: the board's time never runs ahead of the wall clock. ``window`` defaults
        to LOCKSTEP_WINDOW, or PACED_LOCKSTEP_WINDOW when paced."""
        assert self.config.rates is not None
        if window is None:
            window = PACED_LOCKSTEP_WINDOW if paced else LOCKSTEP_WINDOW
        self.lockstep = Lockstep(1.0 / self.config.rates.sample_rate_hz, window, paced)
        self._clock = self.lockstep.clock_ns

    def use_clock(self, clock: str) -> None:
        """Run on the board's clock (before open): ``real`` (the board keeps its own time;
        nothing changes), ``virtual`` (the board runs in lockstep, tick by tick as this host
        reads its samples: a simulated board served on its own, ``sim serve --clock
        virtual``) or ``paced`` (lockstep, never ahead of the wall clock)."""
        if clock not in SIM_CLOCKS:
            raise BadValueError(f"clock must be one of {', '.join(SIM_CLOCKS)}, got {clock!r}")
        if clock != "real":
            self._use_lockstep(paced=clock == "paced")

    def clock_ns(self) -> int:
        """The host's clock for this link: monotonic ns, or on a virtual clock the time of
        the last sample read. Everything that runs on the link's time uses this."""
        return self._clock()

    @property
    def clock(self) -> str:
        """``"real"``, ``"virtual"`` (lockstep with a simulated board) or ``"paced"``
        (lockstep, never faster than the wall clock)."""
        if self.lockstep is None:
            return "real"
        return "paced" if self.lockstep.paced else "virtual"

    async def _grant(self, tick: int) -> None:
        ls = self.lockstep
        assert ls is not None
        if tick > ls.granted:
            if ls.paced:
                now = time.monotonic_ns()
                if ls.wall0_ns is None:
                    # tick 0 is now: the paced clock reads the wall clock, less the lag of
                    # the samples being read (about a window), and never ahead of it; after
                    # a stall it catches up, as a real board's FIFO would
                    ls.wall0_ns = ls.origin_ns = now
                ahead_ns = tick * ls.period_ns - (now - ls.wall0_ns)
                if ahead_ns > 0:
                    await asyncio.sleep(ahead_ns * 1e-9)  # the board waits for the wall clock
                if tick <= ls.granted:  # another task granted it while this one slept
                    return
            ls.granted = tick
            await self._send(SimClock(tick % U32_MODULUS))

    # ---------------------------------------------------------------- properties
    @property
    def state(self) -> LifecycleState:
        """Host-side lifecycle state."""
        return self._state

    @property
    def n_channels(self) -> int:
        return self._n

    def budget(self) -> LinkBudget:
        """This link's computed load for the configured rates."""
        return self._budget()

    def _transition(self, event: Event) -> None:
        self._state = next_state(self._state, event)

    # ---------------------------------------------------------------- lifecycle
    async def open(self) -> None:
        """Connect (motion stays disabled) and wait for the device's first heartbeat.

        Raises LinkBudgetError if the configured rates exceed 70 % of the link, and
        BackendUnavailableError if the link cannot be opened or no device answers.
        """
        next_state(self._state, Event.OPEN)  # validate before touching hardware
        check_budget(self._budget())
        self._reset_stream()
        self.stats = LinkStats()
        self._decoder_seen = None
        self.device = DeviceStatus()
        if self.lockstep is not None:
            # a new board starts at tick 0
            self._use_lockstep(self.lockstep.window, self.lockstep.paced)
        await self._open_link()
        self._queue = asyncio.Queue(self.config.queue_size)
        self._device_changed = asyncio.Event()
        self._opened_ns = self._clock()
        self._transition(Event.OPEN)
        self._tasks = [asyncio.create_task(self._rx_loop(), name=f"rx {self.url}")]
        self._hb_counter = 0  # each connection's heartbeats count from 0
        if self.lockstep is None or self.lockstep.paced:
            # on the virtual clock the grants are the host's heartbeats (the board's watchdog
            # counts a grant as one): a heartbeat every 10 ms of wall time would only cost a
            # send, and a wake-up of the board, each
            self._tasks.append(
                asyncio.create_task(self._heartbeat_loop(), name=f"heartbeat {self.url}")
            )
        try:
            await self._wait(lambda: self.device.state is not None, self.config.connect_timeout_s)
        except TimeoutError:
            await self.close()
            raise BackendUnavailableError(
                f"no device heartbeat on {self.url} within {self.config.connect_timeout_s} s: "
                "check that the board is powered and connected, and the bus settings "
                "(bitrate, node offset, baud)"
            ) from None
        except DisconnectedError as exc:
            await self.close()
            raise BackendUnavailableError(
                f"{self.url}: link went away while connecting: {exc}"
            ) from exc
        if self.device_info is None:
            # the board sends DEVICE_INFO at 10 Hz: the first may have gone before we listened
            with contextlib.suppress(TimeoutError):
                await self._wait(lambda: self.device_info is not None, DEVICE_INFO_WAIT_S)
        info = self.device_info
        if self.config.board_range and info is not None:
            # the board says what its cells read: its nominal range, not an assumed one
            n = self._n
            lc = LoadCellCalibration(
                n_channels=n,
                gain_n_per_count=(1.0 / info.counts_per_n,) * n,
                offset_counts=(float(info.offset_counts),) * n,
            )
            # the samples that came while connecting were converted with the old range
            self.use_load_cells(lc)

    def use_load_cells(self, load_cells: LoadCellCalibration) -> None:
        """Convert counts with ``load_cells`` from now on (a tare, the board's range),
        the samples received and not yet read included: they come after whatever the new
        conversion was made from, and how many wait depends on the machine's load."""
        self.calibration = replace(self.calibration, load_cells=load_cells)
        q = self._queue
        if q is None:
            return
        queued = [q.get_nowait() for _ in range(q.qsize())]
        for item in queued:
            if isinstance(item, Sample):
                item = replace(item, forces_n=load_cells.to_n(item.counts))
            q.put_nowait(item)

    async def close(self) -> None:
        """Disable motion (best effort), stop the tasks and release the link."""
        if self._state is LifecycleState.CLOSED:
            return
        if self._state is LifecycleState.ENABLED and self._disconnected is None:
            with contextlib.suppress(BackendError):
                await self._send(DeviceCommand(Command.DISABLE))
        for t in self._tasks:
            t.cancel()
        if self.lockstep is not None and self._queue is not None:
            # a reader or a wait blocked on the lockstep board must not wait for its timeout
            self._put(BackendStateError(f"{self.url}: the backend was closed"))
            if self._device_changed is not None:
                self._device_changed.set()
        # gather, not suppress: a cancellation of close() itself must still propagate
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        try:
            await self._close_link()
        finally:
            self._transition(Event.CLOSE)

    async def __aenter__(self) -> Backend:
        await self.open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ---------------------------------------------------------------- reading
    async def read_sample(self, timeout_s: float | None = None) -> Sample:
        """The next sample in stream order; raises the typed error of a detected fault.

        Never hangs: with no sample within ``timeout_s`` (default
        ``config.sample_timeout_s``) it raises HeartbeatTimeoutError (and the backend
        goes to FAULT); after a disconnect it raises DisconnectedError.
        """
        q = self._queue
        if self._state is LifecycleState.CLOSED or q is None:
            raise BackendStateError("cannot read: the backend is closed; open() it first")
        if self.lockstep is not None:
            return await self._read_lockstep(q, timeout_s)
        if q.empty():
            if self._disconnected is not None:
                raise self._disconnected
            timeout = self.config.sample_timeout_s if timeout_s is None else timeout_s
            # a future that the next queued item (or the timer) completes: a fraction of
            # what asyncio.timeout around q.get() costs per sample (a Timeout, a task
            # cancellation path); cancelling the read cancels only its own future
            loop = asyncio.get_running_loop()
            deadline = loop.time() + timeout
            while q.empty():
                if self._disconnected is not None:
                    raise self._disconnected
                if loop.time() >= deadline:
                    await asyncio.sleep(0.001)  # after a host stall: let pending I/O land
                    if not q.empty():
                        break
                    err = HeartbeatTimeoutError(
                        f"no load-cell sample from {self.url} for {timeout * 1e3:.0f} ms "
                        f"(last seq {self._last_seq})"
                    )
                    self._latch_fault()
                    self.stats.heartbeat_timeouts += 1
                    raise err
                wake = loop.create_future()
                self._reader_wakes.append(wake)
                timer = loop.call_at(deadline, _set_none, wake)
                try:
                    await wake
                finally:
                    timer.cancel()
                    wakes = self._reader_wakes
                    if wakes and wake in wakes:  # woken by the timer, or cancelled
                        wakes.remove(wake)
        item = q.get_nowait()
        if isinstance(item, BackendError):
            raise item
        return item

    async def _read_lockstep(
        self, q: asyncio.Queue[Sample | BackendError], timeout_s: float | None
    ) -> Sample:
        """:meth:`read_sample` on a virtual clock: the read grants the board its next
        tick; waiting for the board is no fault unless it is silent for
        LOCKSTEP_SAMPLE_TIMEOUT_S of wall time (a slow board only makes time slower)."""
        ls = self.lockstep
        assert ls is not None
        timeout = max(
            self.config.sample_timeout_s if timeout_s is None else timeout_s,
            LOCKSTEP_SAMPLE_TIMEOUT_S,
        )
        waited = 0.0
        while q.empty():
            if self._disconnected is not None:
                raise self._disconnected
            await self._grant(max(ls.received, ls.read) + 1)
            try:
                async with asyncio.timeout(LOCKSTEP_REGRANT_S):
                    item = await q.get()
                break
            except TimeoutError:
                waited += LOCKSTEP_REGRANT_S
                if waited >= timeout:
                    err = HeartbeatTimeoutError(
                        f"no load-cell sample from {self.url} for {waited:.0f} s of wall time "
                        f"on the virtual clock (last seq {self._last_seq}, tick {ls.granted} "
                        "granted)"
                    )
                    self._latch_fault()
                    self.stats.heartbeat_timeouts += 1
                    raise err from None
                if self._state is LifecycleState.CLOSED:
                    raise BackendStateError(f"{self.url}: closed during a read") from None
                # a second of silence: the granted ticks ran and their samples were lost
                # (dropped or damaged frames), or the board is slow; one more tick either way
                ls.regrants += 1
                await self._grant(ls.granted + 1)
        else:
            item = q.get_nowait()
        if isinstance(item, BackendError):
            raise item
        ls.read = max(ls.read, ls.tick_of(item.stamp_ns))
        if ls.granted - ls.read <= ls.window // 2:
            # in batches of half the window: half the grant traffic, and the schedule is
            # still a function of the ticks read alone (so a run repeats tick for tick)
            await self._grant(ls.read + ls.window)
        return item

    @property
    def pending_samples(self) -> int:
        """Samples received and not yet taken by :meth:`read_sample`."""
        q = self._queue
        return 0 if q is None else q.qsize()

    async def samples(self) -> AsyncIterator[Sample]:
        """Iterate over samples until the backend is closed (errors propagate)."""
        while self._state is not LifecycleState.CLOSED:
            yield await self.read_sample()

    async def tare(self, n_samples: int = 200) -> Calibration:
        """Average ``n_samples`` samples and make them read 0 N (returns the new calibration).

        It reads the samples itself: not while a service loop reads this backend (use
        ``AcquisitionService.tare``, which also clears a stuck-cell latch)."""
        acc = np.zeros(self._n)
        for _ in range(n_samples):
            acc += (await self.read_sample()).counts
        self.use_load_cells(self.calibration.load_cells.tared(acc / n_samples))
        return self.calibration

    # ---------------------------------------------------------------- motion
    @property
    def last_setpoints_m(self) -> tuple[float, ...] | None:
        """The last setpoints the command limits accepted (the pose at ``enable()`` until
        the first one); None before motion was ever enabled. A move that follows another
        starts here, not at the measured positions, which lag the commands."""
        return None if self._motion is None else self._motion.positions_m

    @property
    def fault_hint(self) -> str:
        """How a latched fault of this board is cleared (the end of the error's line)."""
        return f"clear it first with: continuum-wrench reset --backend {self.url} --clear"

    async def enable(self) -> None:
        """Enable motion (one explicit call); waits until the board reports ENABLED."""
        if self._state is LifecycleState.FAULT:
            raise DeviceFaultError(
                f"{self.url}: a fault is latched ({self.device.fault.name}); {self.fault_hint}"
            )
        next_state(self._state, Event.ENABLE)
        ls = self.lockstep
        if (ls is None or ls.paced) and time.monotonic() >= self._hb_suspended_until:
            # the board accepts ENABLE only within its watchdog time of the host's last
            # heartbeat (docs/protocol.md): the host asking proves it alive first, whatever
            # a busy loop did to the heartbeat task's timing (on clock=virtual the grants
            # are the heartbeats)
            await self._send_heartbeat()
        await self._send(DeviceCommand(Command.ENABLE))
        st = await self.wait_device_state(DeviceState.ENABLED, DeviceState.FAULT)
        if st.state is DeviceState.FAULT:
            raise DeviceFaultError(f"{self.url}: device refused enable: fault {st.fault.name}")
        self._transition(Event.ENABLE)
        now = self._clock()
        pos = self.device.positions_m or (0.0,) * self._n
        self._motion = MotionState(tuple(pos), (0.0,) * self._n)
        self._last_cmd_ns = now
        self._sent_any = False

    async def disable(self) -> None:
        """Disable motion; waits until the board no longer reports ENABLED."""
        self._transition(Event.DISABLE)  # host intent first: the board's DISABLED is expected
        await self._send(DeviceCommand(Command.DISABLE))
        await self.wait_device_state(DeviceState.DISABLED, DeviceState.FAULT)

    async def reset_fault(self) -> None:
        """Clear a latched fault on the board and the host; motion stays disabled."""
        next_state(self._state, Event.RESET)
        if self._disconnected is not None:
            raise self._disconnected
        # only a heartbeat sent after the reset proves the board's state: the cached one may
        # be the last heard before a heartbeat loss
        heard = self._heartbeats
        await self._send(DeviceCommand(Command.FAULT_RESET))
        timeout = self.config.command_timeout_s
        try:
            await self._wait(
                lambda: self._heartbeats > heard and self.device.state is DeviceState.DISABLED,
                timeout,
            )
        except TimeoutError:
            if self._heartbeats == heard:
                raise HeartbeatTimeoutError(
                    f"{self.url}: no device heartbeat within {timeout} s of FAULT_RESET "
                    "(waited for one saying DISABLED); the board is silent, the fault stays "
                    "latched"
                ) from None
            exc = HeartbeatTimeoutError(
                f"{self.url}: device did not reach DISABLED within {timeout} s of FAULT_RESET "
                f"(its last heartbeat says {self._state_name()})"
            )
            raise DeviceFaultError(
                f"{self.url}: the device did not clear its fault ({self.device.fault.name}); "
                "its cause is still present"
            ) from exc
        self._hb_missing = False
        self._transition(Event.RESET)

    def setpoint_due(self, t_ns: int | None = None) -> bool:
        """Whether :meth:`write_setpoints` at ``t_ns`` (default now) would send: the first
        setpoint, or 0.9 periods of ``config.rates.setpoint_rate_hz`` after the last sent
        one. A caller whose setpoints cost something to compute (a planned move) skips the
        cycles in between."""
        assert self.config.rates is not None
        rate = self.config.rates.setpoint_rate_hz
        if rate <= 0:
            raise BackendStateError("setpoint_rate_hz is 0: this link carries no setpoints")
        if not self._sent_any:
            return True
        t = self._clock() if t_ns is None else int(t_ns)
        return (t - self._last_cmd_ns) / 1e9 >= 0.9 / rate

    async def write_setpoints(
        self,
        positions_m: Sequence[float] | np.ndarray,
        *,
        t_ns: int | None = None,
        final: bool = False,
    ) -> bool:
        """Command every actuator's position (metres); checked against the limits.

        ``t_ns`` is the command time on the host's monotonic clock (default: now). The
        link carries setpoints at most at ``config.rates.setpoint_rate_hz`` (the budget
        was checked for that rate): a call sooner than 0.9 periods after the last sent
        setpoint is validated but not sent, and returns False. The velocity and
        acceleration limits apply between sent setpoints, over the time between them.
        ``final`` (a move's last setpoint, its goal) is sent even inside the period.
        """
        if self._state is not LifecycleState.ENABLED:
            if self._state is LifecycleState.FAULT:
                raise DeviceFaultError(f"{self.url}: fault latched; setpoint refused")
            raise BackendStateError(
                f"cannot write setpoints while {self._state.value}; call enable() first"
            )
        t = self._clock() if t_ns is None else int(t_ns)
        dt = (t - self._last_cmd_ns) / 1e9
        limits = self.config.limits
        assert limits is not None
        if not final and not self.setpoint_due(t):
            check_setpoints(limits, positions_m)  # still reject bad values at once
            self.stats.setpoints_skipped += 1
            return False
        motion = check_setpoints(limits, positions_m, self._motion, dt if dt > 0 else None)
        counts = self.calibration.encoder.to_counts(positions_m)
        await self._send(ActuatorSetpoints(counts))
        self._motion, self._last_cmd_ns, self._sent_any = motion, t, True
        self.stats.setpoints_sent += 1
        return True

    async def wait_device_state(
        self, *states: DeviceState, timeout_s: float | None = None
    ) -> DeviceStatus:
        """Wait until the board reports one of ``states``; HeartbeatTimeoutError if not."""
        timeout = self.config.command_timeout_s if timeout_s is None else timeout_s
        try:
            await self._wait(lambda: self.device.state in states, timeout)
        except TimeoutError:
            raise HeartbeatTimeoutError(
                f"{self.url}: device did not reach {' or '.join(s.name for s in states)} "
                f"within {timeout} s (its last heartbeat says {self._state_name()})"
            ) from None
        return self.device

    def _state_name(self) -> str:
        st = self.device.state
        return "nothing yet" if st is None else st.name

    async def _wait(self, predicate: Callable[[], bool], timeout_s: float) -> None:
        ev = self._device_changed
        assert ev is not None
        if self.lockstep is not None:
            await self._wait_lockstep(predicate, timeout_s, ev)
            return
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if self._disconnected is not None:
                raise self._disconnected
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError
            ev.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await ev.wait()

    async def _wait_lockstep(
        self, predicate: Callable[[], bool], timeout_s: float, ev: asyncio.Event
    ) -> None:
        """:meth:`_wait` on a virtual clock: grant one tick at a time until the predicate
        holds, for at most ``timeout_s`` of board time (the samples of those ticks queue
        for the reader)."""
        ls = self.lockstep
        assert ls is not None
        ticks = math.ceil(timeout_s * 1e9 / ls.period_ns)
        end = max(ls.received, ls.read) + ticks
        silent = 0.0
        while not predicate():
            if self._disconnected is not None:
                raise self._disconnected
            if ls.received >= ls.granted:
                if ls.received >= end:
                    raise TimeoutError
                await self._grant(ls.received + 1)
            ev.clear()
            try:
                async with asyncio.timeout(LOCKSTEP_REGRANT_S):
                    await ev.wait()
                silent = 0.0
            except TimeoutError:
                silent += LOCKSTEP_REGRANT_S
                if silent >= LOCKSTEP_SAMPLE_TIMEOUT_S:
                    raise
                if self._state is LifecycleState.CLOSED:
                    raise BackendStateError(f"{self.url}: closed during a wait") from None
                ls.regrants += 1  # lost samples (or a slow board): one more tick
                await self._grant(ls.granted + 1)

    # ---------------------------------------------------------------- receive side
    async def _rx_loop(self) -> None:
        while True:
            try:
                msgs = await self._receive(self.config.poll_s)
            except DisconnectedError as exc:
                self._disconnect(exc)
                return
            self._deliver(msgs, self._received_wire_ns())

    def _received_wire_ns(self) -> list[int | None] | None:
        """Per message of the last ``_receive``, its frames' receive time (None: unknown)."""
        return None

    def _deliver(self, msgs: list[Message], wire_ns: Sequence[int | None] | None = None) -> None:
        """Handle messages that arrived together (one stamp), watching the heartbeat.

        Drivers whose bytes arrive through a loop callback call this from the callback
        directly (one hand-over less per sample); their ``_receive`` then only waits.
        ``wire_ns`` is None (the link cannot stamp this batch) or holds one stamp per
        message (host monotonic clock): when each message's last frame reached the host.
        The device-heartbeat watch runs after every message, so that its error follows
        the sample that exceeded the limit even inside a batch (after a host stall).
        """
        ls = self.lockstep
        now = self._clock() if ls is None else ls.origin_ns + ls.received * ls.period_ns
        if ls is not None:
            wire_ns = None  # the link's receive stamps are wall time, not board time
        hb_limit = self._hb_limit
        for i, m in enumerate(msgs):
            if ls is not None:
                # a message's board time is that of the last sample before it in the
                # stream, not of the batch's start: batching depends on the machine's load
                now = ls.origin_ns + ls.received * ls.period_ns
            elif wire_ns is not None and isinstance(m, LoadCellSample):
                w = wire_ns[i]
                # a stamp from another clock (hardware, boot-relative) or a stepped wall
                # clock is no receive time of this sample: rather none than a wrong one
                ok = w is not None and now - WIRE_STAMP_WINDOW_NS <= w <= now
                self._wire_ns = w if ok else None
            self._handle(m, now)
            if self._samples_since_hb > hb_limit and not self._hb_missing:
                self._check_heartbeat(now)
        self._wire_ns = None
        self._sync_decoder_stats()
        slot = self._hb_slot
        if slot is not None and not slot[1].done() and time.monotonic() >= slot[0]:
            slot[1].set_result(None)  # the host heartbeat is due: it rides on this wake-up

    def _sync_decoder_stats(self) -> None:
        errors = self._decoder_errors()
        if errors == self._decoder_seen:
            return  # nothing new (the common case, after every batch of frames)
        self._decoder_seen = errors
        for k, v in errors.items():
            setattr(self.stats, k, v)

    def _handle(self, m: Message, now: int) -> None:
        if isinstance(m, LoadCellSample):
            self._on_sample(m, now)
        elif isinstance(m, DeviceHeartbeat):
            self._on_heartbeat(m, now)
        elif isinstance(m, DeviceFault):
            self.device = replace(self.device, last_fault=m)
            self._fault(
                DeviceFaultError(
                    f"{self.url}: device fault {m.fault.name}"
                    + ("" if m.actuator == 255 else f" on actuator {m.actuator}")
                )
            )
        elif isinstance(m, ActuatorFeedback):
            pos = self.calibration.encoder.to_m(m.positions_counts)
            self.device = _status_with(
                self.device,
                positions_counts=m.positions_counts,
                positions_m=tuple(pos.tolist()),
                feedback_ns=now,
            )
        elif isinstance(m, ActuatorStatus):
            self.device = _status_with(
                self.device, actuator_states=m.states, actuator_faults=m.faults
            )
        elif isinstance(m, DeviceInfo):
            self.device_info = m
            if self._device_changed is not None:
                self._device_changed.set()
        # Host-to-device messages seen on a shared bus are ignored.

    def _on_sample(self, m: LoadCellSample, now: int) -> None:
        ls = self.lockstep
        if ls is not None:
            now = ls.receive(m.seq)  # the stamp is the sample's tick on the board's clock
            assert self._device_changed is not None
            self._device_changed.set()  # a lockstep wait advances one tick at a time
        lost = 0
        if self._last_seq is not None:
            lost = (m.seq - self._last_seq - 1) % SEQ_MODULUS
            if lost:
                self.stats.gaps += 1
                self.stats.lost_samples += lost
        self._last_seq = m.seq
        # plain Python on 3n small ints: an order of magnitude cheaper than numpy here;
        # the per-channel flags only for a sample at a rail or with a long run (C-speed
        # scans of the tuple first: nothing per channel on a healthy stream)
        raw = m.counts
        pairs = zip(self._run, raw, self._last_counts, strict=True)
        run = self._run = [r + 1 if c == c0 else 0 for r, c, c0 in pairs]
        stuck_after = self.config.stuck_window - 1
        flagged = any(m.status)
        flags: list[int] | tuple[int, ...] = m.status
        if 0 in raw or ADC_MAX in raw or max(run) >= stuck_after:
            flags = list(m.status)
            for i, c in enumerate(raw):
                if c == 0:
                    flags[i] |= _LOW
                elif c == ADC_MAX:
                    flags[i] |= _HIGH
                if run[i] >= stuck_after:
                    flags[i] |= _STUCK
            flagged = True
        self._last_counts = raw
        self.stats.samples += 1
        self._samples_since_hb += 1
        q = self._queue
        assert q is not None
        if q.full():
            # Nobody is reading fast enough: drop this sample, and tell the reader through
            # the next sample's ``lost`` (and the gap counters) rather than silently.
            self.stats.queue_overruns += 1
            self._overflow += 1
            return
        if self._overflow:
            self.stats.gaps += 0 if lost else 1
            self.stats.lost_samples += self._overflow
            lost += self._overflow
            self._overflow = 0
        counts = np.array(raw, dtype=np.int64)
        # the flag tuples are built only for a sample that has a flag (the empty tuple is
        # shared): nothing per sample on a healthy stream
        saturated: tuple[int, ...] = ()
        stuck: tuple[int, ...] = ()
        if flagged:
            saturated = tuple(i for i, f in enumerate(flags) if f & _RAIL)
            stuck = tuple(i for i, f in enumerate(flags) if f & _STUCK and not f & _RAIL)
        sample = Sample(
            now,
            m.seq,
            counts,
            self.calibration.load_cells.to_n(counts),
            np.array(flags, dtype=np.uint8),
            lost,
            saturated,
            self.device.positions_m,
            self._wire_ns,
            stuck,
        )
        q.put_nowait(sample)
        if self._reader_wakes:
            self._wake_readers()

    def _put(self, item: BackendError) -> None:
        """Queue an error in stream order; errors are never dropped (one slot is kept)."""
        q = self._queue
        assert q is not None
        if q.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                q.get_nowait()
                self.stats.queue_overruns += 1
                self._overflow += 1
        q.put_nowait(item)
        if self._reader_wakes:
            self._wake_readers()

    def _wake_readers(self) -> None:
        """An item was queued: every read_sample waiting on the empty queue looks again."""
        wakes, self._reader_wakes = self._reader_wakes, []
        for w in wakes:
            if not w.done():
                w.set_result(None)

    def _on_heartbeat(self, m: DeviceHeartbeat, now: int) -> None:
        last = self.device.heartbeat_ns
        if last is not None and now - last > self.config.device_heartbeat_timeout_s * 0.5e9:
            self.stats.late_heartbeats += 1
        if m.state is not self.device.state and (ls := self.lockstep) is not None:
            # the board tick of this report: that of the sample after it (a tick's sample
            # comes last), whatever the host's reader has reached (device_state_tick)
            self.device_state_tick = ls.received + 1
        self.device = _status_with(self.device, state=m.state, fault=m.fault, heartbeat_ns=now)
        self._heartbeats += 1
        self._hb_missing = False
        self._samples_since_hb = 0
        if m.state is DeviceState.FAULT and self._state is not LifecycleState.FAULT:
            self._fault(DeviceFaultError(f"{self.url}: device in FAULT ({m.fault.name})"))
        elif m.state is DeviceState.DISABLED and self._state is LifecycleState.ENABLED:
            self._fault(DeviceFaultError(f"{self.url}: device disabled motion on its own"))
        assert self._device_changed is not None
        self._device_changed.set()

    def _check_heartbeat(self, now: int) -> None:
        """Device heartbeat watch, counted in samples (the board's own clock).

        Counting samples rather than host time keeps a stall of the host (a VM pause,
        the GIL) from looking like a silent board; a board that stops everything is
        caught by the sample timeout of :meth:`read_sample` instead. Called by
        :meth:`_deliver` after the sample that exceeds the limit.
        """
        if self._hb_missing or self._state is LifecycleState.CLOSED:
            return
        limit = self._hb_limit
        if self._samples_since_hb > limit:
            self._hb_missing = True
            self.stats.heartbeat_timeouts += 1
            self._fault(
                HeartbeatTimeoutError(
                    f"{self.url}: no device heartbeat for {self._samples_since_hb} samples "
                    f"(limit {limit} = {self.config.device_heartbeat_timeout_s * 1e3:.0f} ms)"
                )
            )

    def _latch_fault(self) -> None:
        if self._state in (LifecycleState.CONNECTED, LifecycleState.ENABLED):
            self._transition(Event.FAULT)

    def _fault(self, exc: BackendError) -> None:
        if isinstance(exc, DeviceFaultError):
            if self._state is LifecycleState.FAULT and self.stats.device_faults:
                # Already latched for a device fault: one report per fault episode.
                return
            self.stats.device_faults += 1
        self._latch_fault()
        self._put(exc)
        if self._device_changed is not None:
            self._device_changed.set()

    def _disconnect(self, exc: DisconnectedError) -> None:
        """Report the end of the link once (the send and the receive side may both see it)."""
        if self._disconnected is not None:
            return
        self._disconnected = exc
        self._latch_fault()
        self._put(exc)
        if self._device_changed is not None:
            self._device_changed.set()

    def suspend_heartbeat(self, duration_s: float) -> None:
        """Stop sending host heartbeats for ``duration_s`` (commissioning: prove that the
        board's watchdog disables motion). Everything else goes on."""
        self._hb_suspended_until = time.monotonic() + duration_s

    async def _send_heartbeat(self) -> None:
        """One HOST_HEARTBEAT (the counter advances by one per heartbeat, taken before the
        send waits: ``enable`` and the heartbeat task never send the same counter)."""
        counter = self._hb_counter
        self._hb_counter = (counter + 1) % 256
        await self._send(HostHeartbeat(counter))

    async def _heartbeat_loop(self) -> None:
        period = self.config.host_heartbeat_period_s
        while True:
            if time.monotonic() < self._hb_suspended_until:
                await asyncio.sleep(period)
                continue
            try:
                await self._send_heartbeat()
            except DisconnectedError as exc:
                # the send side can see the end first: the board's last messages, still
                # in the receive buffer, come before the error (stream order)
                self._drain_receive()
                self._disconnect(exc)
                return
            await self._wait_heartbeat_slot(period)

    async def _wait_heartbeat_slot(self, period: float) -> None:
        """Wait ``period``, ended by the first batch of messages after it (``_deliver``):
        the heartbeat then goes out in a wake-up the loop makes anyway, not in one of its
        own (100 a second, each a cold start of the loop); at the latest after
        HEARTBEAT_LATEST_PERIODS periods when nothing arrives."""
        loop = asyncio.get_running_loop()
        wake = loop.create_future()
        self._hb_slot = (time.monotonic() + period, wake)
        timer = loop.call_later(HEARTBEAT_LATEST_PERIODS * period, _set_none, wake)
        try:
            await wake
        finally:
            timer.cancel()
            self._hb_slot = None

    # ---------------------------------------------------------------- driver hooks
    @abc.abstractmethod
    async def _open_link(self) -> None:
        """Acquire the port / bus; raise BackendUnavailableError naming the fix."""

    @abc.abstractmethod
    async def _close_link(self) -> None:
        """Release the port / bus."""

    @abc.abstractmethod
    async def _send(self, msg: Message) -> None:
        """Encode and write one message; DisconnectedError if the link is gone."""

    @abc.abstractmethod
    async def _receive(self, timeout_s: float) -> list[Message]:
        """Decoded messages that arrived within ``timeout_s`` ([] if none)."""

    def _drain_receive(self) -> None:
        """Hand to :meth:`_deliver`, without waiting, what the receive side already holds
        (called when the send side found the link gone, before that is reported). Drivers
        whose received data can wait unread override it; the default does nothing."""
        return

    @abc.abstractmethod
    def _decoder_errors(self) -> dict[str, int]:
        """Codec drop counters, keyed by LinkStats field names."""

    @abc.abstractmethod
    def _budget(self) -> LinkBudget:
        """The link's load for ``config.rates``."""
