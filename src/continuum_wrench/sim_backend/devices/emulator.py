"""Device emulator base: a thread that paces itself with its own clock and runs the model.

Pacing: sleep until shortly before each deadline, then spin (NOTES.md: ``time.sleep``
alone is too coarse). Deadlines are absolute (``start + k * period``); after a stall the
board catches up by emitting the missed ticks back to back, as an ADC with a FIFO would,
so a late host thread does not turn into sequence gaps. A stall longer than
``max_catch_up_s`` is given up on (counted in ``overruns``: the samples are lost).

Transport faults (drop, corruption, disconnect) are applied here, on the way out; model
faults are applied in :class:`DeviceModel`.

Two clocks (``clock``):

- ``"real"`` (the default): the pacing above. Ticks given up after a long stall are
  counted in ``overruns`` and their sequence numbers are skipped, so the host sees the
  gap instead of a silently slower board.
- ``"virtual"``: lockstep with the host (``sim://?clock=virtual``). Tick k runs once the
  host has granted it (a SIM_CLOCK message with a tick >= k, sent over the same bus and
  codec as every other message); the host messages that arrived before that grant are
  applied in that tick, those after it wait for the next. Tick k's time is
  ``start + k * period`` whatever the wall clock says, so a run gives the same samples on
  a quiet or a busy machine, and runs as fast as both sides can compute. A grant proves
  the host alive to the board's watchdog, as a heartbeat does. A host counts its ticks
  from 0: a grant of tick 0 after others is a new host (a board served on its own,
  ``sim serve --clock virtual``, outlives each host), and the board counts that host's
  ticks from its own next tick, with the samples' sequence restarting at 0; a board the
  host before left ENABLED latches HOST_HEARTBEAT_LOST (that host is gone).
"""

from __future__ import annotations

import abc
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from continuum_wrench.actuation.messages import U32_MODULUS, LoadCellSample, Message, SimClock
from continuum_wrench.errors import BackendStateError, BadValueError
from continuum_wrench.sim_backend.devices.faults import FaultPlan
from continuum_wrench.sim_backend.devices.model import DeviceModel

__all__ = ["CLOCKS", "DeviceEmulator", "EmulatorStats", "prepared_loads"]

#: the clocks of a simulated board (module doc); ``paced`` is ``virtual`` on the board,
#: the host holding its grants back to the wall clock
CLOCKS = ("real", "virtual", "paced")
#: how long a lockstep board waits for input at a time before it checks for stop
LOCKSTEP_POLL_S = 0.05


def prepared_loads(plant: object, tables: Sequence[Mapping[str, Any]]) -> Callable[[], None]:
    """The plant's ``prepare_loads(tables)``: the tables checked now (a typed error names a
    bad key), the returned call replaces the loads; a plant without loads is refused."""
    prepare = getattr(plant, "prepare_loads", None)
    if not callable(prepare):
        raise BackendStateError(f"the plant {type(plant).__name__} cannot change its loads")
    action: Callable[[], None] = prepare(tables)
    return action


@dataclass
class EmulatorStats:
    """Device-side transport counters."""

    messages_sent: int = 0
    messages_received: int = 0
    dropped: int = 0  # injected drops
    corrupted: int = 0  # frames with at least one injected corrupt byte
    #: losses for want of a reader or of link time (baud): on serial a frame dropped or a
    #: burst discarded, on CAN a message
    tx_overruns: int = 0
    overruns: int = 0  # ticks skipped after a long stall
    late_ticks: int = 0  # ticks run more than one period late
    decode_errors: int = 0
    grants: int = 0  # lockstep: SIM_CLOCK messages taken
    late_commands: int = 0  # lockstep: at_host_tick actions run after their tick


class DeviceEmulator(abc.ABC):
    """Runs a :class:`DeviceModel` in a thread, talking over a concrete transport."""

    def __init__(
        self,
        model: DeviceModel,
        *,
        spin_s: float = 150e-6,
        max_catch_up_s: float = 0.5,
        record_samples: bool = False,
        on_tick: Callable[[int], None] | None = None,
        clock: str = "real",
    ) -> None:
        if clock not in CLOCKS:
            raise BadValueError(f"emulator clock must be one of {CLOCKS}, got {clock!r}")
        #: "real" (paced by the monotonic clock) or "virtual" (lockstep with the host)
        self.clock = clock
        self.model = model
        #: called at the end of every tick with its time (e.g. to publish the plant's truth)
        self.on_tick = on_tick
        self.faults: FaultPlan = model.faults
        self.stats = EmulatorStats()
        self.period_ns = int(model.config.sample_period_s * 1e9)
        self.spin_ns = int(spin_s * 1e9)
        self.max_catch_up_ns = int(max_catch_up_s * 1e9)
        self._rng = np.random.default_rng(model.faults.seed + 1)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._start_ns = 0
        self.disconnected = threading.Event()
        self._disconnect_req = threading.Event()
        self._drop_seqs: set[int] = set()
        self._drop_lock = threading.Lock()
        #: seq -> counts of every sample actually put on the wire (if record_samples).
        self.sent_samples: dict[int, tuple[int, ...]] | None = {} if record_samples else None
        self.error: BaseException | None = None
        #: lockstep: actions to run at the start of a board tick (at_host_tick), in order
        self._at_tick: deque[tuple[int, Callable[[], None]]] = deque()
        self._at_tick_lock = threading.Lock()

    # ------------------------------------------------------------------ control
    def at_host_tick(self, host_tick: int | None, action: Callable[[], None]) -> None:
        """Run ``action`` in the board thread at the start of the host's tick ``host_tick``,
        before that tick's sample; now where ``host_tick`` is None or no host is in lockstep.

        A run-time command that does not travel on the bus (a load the simulator hangs) takes
        effect at a tick the host names, not at whatever tick the board has reached: on the
        virtual clock the board runs up to a window ahead of the host, by as much as the
        machine's load lets it, so "now" would differ from run to run. The host names the
        first tick it has not granted (the board cannot have run it), so a run repeats tick
        for tick.
        """
        if host_tick is None or self.clock == "real":
            action()
            return
        with self._at_tick_lock:  # mapped to a board tick by the loop (its host's offset)
            self._at_tick.append((host_tick, action))

    def _run_due(self, k: int, offset: int) -> None:
        """Run the at_host_tick actions due at board tick ``k``, the host's tick k - offset
        (lockstep loop)."""
        with self._at_tick_lock:
            due = []
            while self._at_tick and self._at_tick[0][0] + offset <= k:
                tick, action = self._at_tick.popleft()
                if tick + offset < k:
                    self.stats.late_commands += 1
                due.append(action)
        for action in due:
            action()

    def start(self) -> None:
        """Start the device thread."""
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and release the transport."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._close_transport()

    def disconnect(self) -> None:
        """Unplug the device now (from any thread)."""
        self._disconnect_req.set()

    def drop_samples(self, seqs: set[int] | range) -> None:
        """Drop the frames of these sample sequence numbers (from any thread)."""
        with self._drop_lock:
            self._drop_seqs |= set(seqs)

    def inject(self, kind: str, *args: object) -> None:
        """Model fault injection (see :meth:`DeviceModel.inject`)."""
        self.model.inject(kind, *args)

    @property
    def seq(self) -> int:
        """Sequence number of the next sample."""
        return self.model.seq

    # ------------------------------------------------------------------ the loop
    def _run(self) -> None:
        try:
            if self.clock != "real":
                self._loop_lockstep()
            else:
                self._loop()
        except BaseException as exc:  # surfaced to tests / the server via .error
            self.error = exc
            raise

    def _loop(self) -> None:
        period = self.period_ns
        start = time.monotonic_ns()
        self._start_ns = start
        k = 0
        plan = self.faults
        while not self._stop.is_set():
            deadline = start + k * period
            now = time.monotonic_ns()
            if now < deadline:
                sleep_ns = deadline - now - self.spin_ns
                if sleep_ns > 0:
                    time.sleep(sleep_ns / 1e9)
                while time.monotonic_ns() < deadline:
                    pass
            elif now - deadline > self.max_catch_up_ns:
                skipped = (now - deadline) // period
                self.stats.overruns += int(skipped)
                self.model.skip(int(skipped))  # the host sees the lost ticks as a gap
                k += int(skipped)
                deadline = start + k * period
            elif now - deadline > period:
                self.stats.late_ticks += 1
            if self.disconnected.is_set():
                k += 1
                continue
            t_ns = deadline
            if self._disconnect_req.is_set() or (
                plan.disconnect_at_s is not None and t_ns - start >= plan.disconnect_at_s * 1e9
            ):
                self._do_disconnect()
                k += 1
                continue
            out: list[Message] = []
            # host messages are stamped when the board actually reads them, not with the
            # deadline of a late (catch-up) tick: after a stall of this thread the queued
            # heartbeats prove the host alive, and must not trip the watchdog on the
            # catch-up ticks that follow (a real board never stalls behind its host)
            rx_ns = time.monotonic_ns()
            for msg in self._receive():
                self.stats.messages_received += 1
                out += self.model.handle(msg, max(t_ns, rx_ns))
            out += self.model.tick(t_ns)
            self._end_tick(out, t_ns)
            k += 1

    def _end_tick(self, out: list[Message], t_ns: int) -> None:
        """Put a tick's messages on the wire, flush, and publish its truth (both clocks)."""
        for msg in out:
            self._emit(msg)
        self._flush()
        if self.on_tick is not None:
            self.on_tick(t_ns)

    def _loop_lockstep(self) -> None:
        """The virtual clock (module doc): tick k runs once the host granted it."""
        period = self.period_ns
        start = time.monotonic_ns()
        self._start_ns = start
        plan = self.faults
        inbox: deque[Message] = deque()
        granted = -1  # the highest tick granted (unwrapped, board ticks)
        host_granted = -1  # the same in the host's count (from 0 for each host)
        k = 0
        while not self._stop.is_set():
            t_ns = start + k * period
            if self.disconnected.is_set():
                self._stop.wait(LOCKSTEP_POLL_S)
                continue
            if self._disconnect_req.is_set() or (
                plan.disconnect_at_s is not None and t_ns - start >= plan.disconnect_at_s * 1e9
            ):
                self._do_disconnect()
                continue
            out: list[Message] = []
            while granted < k and not self._stop.is_set():
                if not inbox:
                    inbox.extend(self._receive(LOCKSTEP_POLL_S))
                    if self.disconnected.is_set():
                        break
                    continue
                msg = inbox.popleft()
                self.stats.messages_received += 1
                if isinstance(msg, SimClock):
                    self.stats.grants += 1
                    if msg.tick == 0 and host_granted >= 0:
                        # a new host (module doc): its tick 0 is this board's tick k; what
                        # the host before asked for at its ticks is dropped with it
                        host_granted = -1
                        with self._at_tick_lock:
                            self._at_tick.clear()
                        out += self.model.restart_sequence()
                    # the tick counts modulo 2**32: take the grant nearest above the last
                    ahead = (msg.tick - host_granted) % U32_MODULUS
                    if ahead < U32_MODULUS // 2:
                        if host_granted < 0:
                            granted = k - 1  # the host's tick 0 is the board's next tick
                        host_granted += ahead
                        granted += ahead
                    # the host was alive to grant every tick up to ``granted``: a wide
                    # window must not read as host silence between two grants
                    self.model.note_host_alive(max(t_ns, start + granted * period))
                    continue
                out += self.model.handle(msg, t_ns)
            if granted < k:
                continue  # stopped or unplugged while waiting
            if self._at_tick:
                self._run_due(k, granted - host_granted)
            out += self.model.tick(t_ns)
            # the sample last: when the host sees tick k's sample, it has every other message
            # of tick k (a wait that grants one tick at a time then grants at the same tick
            # on every run)
            out.sort(key=lambda m: isinstance(m, LoadCellSample))
            self._end_tick(out, t_ns)
            k += 1

    def _do_disconnect(self) -> None:
        self.disconnected.set()
        self._close_transport()

    def _emit(self, msg: Message) -> None:
        if isinstance(msg, LoadCellSample) and self._drop_seqs:  # (read without the lock:
            # a drop_samples racing this sample takes effect from the next one)
            with self._drop_lock:
                drop = msg.seq in self._drop_seqs
                if drop:
                    self._drop_seqs.discard(msg.seq)
            if drop:
                self.stats.dropped += 1
                return
        rate = self.faults.drop_rate
        if rate and self._rng.random() < rate:
            self.stats.dropped += 1
            return
        if self._send(msg) and isinstance(msg, LoadCellSample) and self.sent_samples is not None:
            self.sent_samples[msg.seq] = msg.counts
        self.stats.messages_sent += 1

    def _corrupt(self, data: bytes) -> tuple[bytes, bool]:
        """Flip bytes at the configured rate; returns (data, whether any changed)."""
        rate = self.faults.corrupt_byte_rate
        if not rate:
            return data, False
        hits = self._rng.random(len(data)) < rate
        if not hits.any():
            return data, False
        b = bytearray(data)
        for i in np.flatnonzero(hits):
            b[i] ^= int(self._rng.integers(1, 256))
        return bytes(b), True

    # ------------------------------------------------------------------ transport hooks
    @abc.abstractmethod
    def _receive(self, timeout_s: float = 0.0) -> list[Message]:
        """Host messages that arrived since the last tick; with ``timeout_s`` > 0 it waits
        up to that long for the first one (the lockstep clock waits for its grant)."""

    @abc.abstractmethod
    def _send(self, msg: Message) -> bool:
        """Put one message on the wire; False if it was lost (corrupted, overrun...)."""

    def _flush(self) -> None:  # noqa: B027 - optional hook
        """End of a tick: push buffered bytes out."""

    @abc.abstractmethod
    def _close_transport(self) -> None:
        """Release the bus / pty (idempotent)."""
