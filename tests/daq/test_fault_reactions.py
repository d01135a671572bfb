"""Fault reactions of the acquisition service, measured on the simulated rig (the fault table).

Each test runs the service on the in-process simulated board (``sim://?process=0``: the
test reaches its emulator to inject faults), with the board at 500 Hz and its watchdog
relaxed, as the other service tests on small busy machines. Everything is driven by
sample counts and by what the loop publishes: a tap sink numbers the samples in the order
the loop published them (the events of a cycle come after its samples), so a detection
bound is a difference of sample indices, never a wall-clock time. Stalls and a late loop
are injected through the clocks the backend and the service take (DESIGN: the loop passes
time to everything), not by sleeping.

The overrun rule is also measured with a loop that falls behind gradually, on a scripted
backend whose stamps and loop clock are synthetic (``test_a_loop_that_falls_behind_...``).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from continuum_wrench.actuation.backend import BackendConfig, Sample
from continuum_wrench.actuation.lifecycle import LifecycleState
from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.daq.service import AcquisitionService
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.errors import SafetyError
from continuum_wrench.estimation import RobotModel

MODEL = RobotModel.reference()
#: the board at 500 Hz with a relaxed watchdog; the in-process board shares the interpreter
LIGHT = {"device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002}}
PSI_DEG = [70.0, -45.0, 60.0, 0.0, 50.0, 150.0]  # bent: the estimate is valid there
#: rules relaxed for the busy machine (stalls of a few hundred ms happen under load); the
#: tests that measure a rule set its threshold and inject far above it
RELAXED = {"stale_after_s": 2.0, "overrun_budget_s": 2.0}
GUARD_S = 60.0  # only against a hang: no assertion depends on it
CELL = 3


class Tap:
    """Sink: numbers the samples as published, with their counts, validity and the events."""

    def __init__(self) -> None:
        self.seqs: list[int] = []
        #: each sample's arrival on the link's clock (``/timing``; the topics' stamps are
        #: the samples' own device times, which a stall of the host does not move)
        self.stamps: list[int] = []
        self.forces: list[np.ndarray] = []
        self.counts: list[np.ndarray] = []
        self.valid: list[bool] = []
        self.events: list[tuple[int, str, str]] = []  # (index of the last sample, code, text)
        self.on_sample: Callable[[int], None] | None = None
        self.changed = asyncio.Event()

    def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        if topic == "/loadcell/raw":
            self.seqs.append(int(record["seq"]))
            self.counts.append(np.array(record["counts"]))
        elif topic == "/backbone/state":
            self.forces.append(np.asarray(record["effort"], dtype=float))
        elif topic == "/wrench/estimate/quality":
            self.valid.append(bool(record["valid"]))
            if self.on_sample is not None:
                self.on_sample(len(self.valid) - 1)
        elif topic == "/timing":
            self.stamps.append(int(record["arrival_ns"]))
        elif topic == "/events":
            self.events.append((len(self.seqs) - 1, record["code"], record["text"]))
        self.changed.set()

    def close(self) -> None:
        pass

    @property
    def n(self) -> int:
        return len(self.valid)

    def event(self, code: str) -> tuple[int, str]:
        hits = [(i, text) for i, c, text in self.events if c == code]
        assert hits, (code, [c for _i, c, _t in self.events])
        return hits[0]

    def codes(self) -> list[str]:
        return [c for _i, c, _t in self.events]

    async def until(self, pred: Callable[[], bool]) -> None:
        """Wait for the loop to publish something that makes ``pred`` true."""
        async with asyncio.timeout(GUARD_S):
            while not pred():
                self.changed.clear()
                await self.changed.wait()


async def _session(
    script: Callable[[AcquisitionService, Any, Tap], Any],
    *,
    supervisor: dict[str, float] | None = None,
    backend_clock: Callable[[], int] | None = None,
    service_clock: Callable[[], int] | None = None,
    bend: bool = True,
) -> tuple[AcquisitionService, Tap, Any]:
    """Open the in-process rig, enable motion, run the loop, (move to a bent pose,) run
    ``script``, stop. Returns the service, the tap and the script's result."""
    tap = Tap()
    cfg = SupervisorConfig(**{**RELAXED, **(supervisor or {})})
    # the link's own clock unless a test injects one (virtual time on the lockstep board);
    # the service takes the backend's clock by default
    clock = {} if backend_clock is None else {"clock_ns": backend_clock}
    async with open_backend("sim://?process=0", scenario=LIGHT, **clock) as b:
        svc = AcquisitionService(
            b, MODEL, [tap], supervisor=Supervisor(cfg), clock_ns=service_clock
        )
        await b.enable()
        loop = asyncio.create_task(svc.run(None))
        try:
            await tap.until(lambda: tap.n > 60)  # past the supervisor's warm-up
            if bend:
                try:
                    await svc.move_to(np.radians(PSI_DEG), duration_s=0.6)
                except SafetyError as exc:  # say why (a rule tripped by the machine's load?)
                    raise AssertionError(f"{exc}: {tap.events}") from exc
                start = tap.n
                await tap.until(lambda: tap.n > start + 20)
                assert all(tap.valid[start:]), "the estimate is valid at the bent pose"
            result = await script(svc, b, tap)
        finally:
            svc.stop()
            await loop
    return svc, tap, result


def _run(script, **kw) -> tuple[AcquisitionService, Tap, Any]:
    return asyncio.run(_session(script, **kw))


# ------------------------------------------------------------------ stuck load cell


def test_a_stuck_cell_invalidates_holds_and_stays_latched_until_a_retare():
    """Row "stuck load cell": the stuck_window-th equal sample (250) holds, the estimate
    is invalid from that sample on, recovery and a reset do not clear it; a tare does."""

    async def script(svc, b, tap):
        r: dict[str, Any] = {"injected_at": tap.n}
        b.emulator.inject("stuck", CELL)
        await tap.until(lambda: "LOAD_CELL_STUCK" in tap.codes())
        r["detected"] = tap.event("LOAD_CELL_STUCK")
        r["state_after_hold"] = b.state
        b.emulator.inject("clear")  # the channel recovers ...
        frozen = tap.counts[-1][CELL]

        def moving() -> int | None:  # the first sample off the frozen value, 100 after it
            off = [i for i in range(idx_stuck, tap.n) if tap.counts[i][CELL] != frozen]
            return off[0] if off and tap.n > off[0] + 100 else None

        idx_stuck = r["detected"][0]
        await tap.until(lambda: moving() is not None)
        r["valid_after_recovery"] = tap.valid[moving() :]
        r["reset_text"] = svc.supervisor.reset(svc.clock()).text  # ... a reset alone: kept
        r["holding_after_reset"] = svc.supervisor.holding
        with pytest.raises(SafetyError, match="held"):
            await svc.move_to(np.radians(PSI_DEG) + 0.01, duration_s=0.6)
        r["tare_n_before"] = b.calibration.load_cells.tare_n
        cal = await svc.tare(50)
        r["tare_n"] = cal.load_cells.tare_n
        r["holding_after_tare"] = svc.supervisor.holding
        n = tap.n
        await tap.until(lambda: tap.n > n + 10)
        r["valid_after_tare"] = tap.valid[n:]
        r["reset_after_tare"] = svc.supervisor.reset(svc.clock()).text
        r["holding_at_end"] = svc.supervisor.holding
        return r

    _svc, tap, r = _run(script)
    idx, text = r["detected"]
    c = np.array([x[CELL] for x in tap.counts])
    # the run of equal counts that ended in the detection, and its frozen part
    run = 1
    while c[idx - run] == c[idx]:
        run += 1
    since_inject = idx - r["injected_at"]  # includes the samples in flight at the inject
    window = BackendConfig().stuck_window
    assert run == window, (run, c[idx - 30 : idx + 1])  # stuck_window equal samples
    # window - 1 frozen samples after the last live one, less the live samples just before
    # the inject that happened to read the same count (0.57 counts of noise repeats a count)
    live_repeats = 0
    while c[r["injected_at"] - 1 - live_repeats] == c[idx]:
        live_repeats += 1
    assert since_inject >= window - 2 - live_repeats, (since_inject, live_repeats)
    assert f"[{CELL}]" in text and f"{window} samples" in text and "held" in text
    assert not tap.valid[idx] and tap.valid[idx - 1]  # invalid from the detecting sample on
    assert r["state_after_hold"] is not LifecycleState.ENABLED  # motion disabled
    assert not any(r["valid_after_recovery"])  # recovered, still latched
    assert "hold kept" in r["reset_text"] and r["holding_after_reset"]
    assert tap.codes().count("LOAD_CELL_STUCK") == 1
    _tare_i, tare_text = tap.event("TARE")
    assert "50 samples" in tare_text and "mean counts" in tare_text
    assert r["tare_n"] != r["tare_n_before"]
    assert "STUCK_CLEARED" in tap.codes() and r["holding_after_tare"]
    assert all(r["valid_after_tare"])
    assert "hold cleared" in r["reset_after_tare"] and not r["holding_at_end"]
    print(f"\nstuck: held on the {run}th equal sample, {since_inject} samples after inject")


def test_a_move_is_aborted_by_a_stuck_cell_and_a_tare_on_a_stuck_cell_fails():
    async def script(svc, b, tap):
        move = asyncio.create_task(svc.move_to(np.radians(PSI_DEG) + 0.05, duration_s=2.0))
        n = tap.n
        await tap.until(lambda: tap.n > n + 5)
        b.emulator.inject("stuck", CELL)
        with pytest.raises(SafetyError, match="aborted"):
            await move
        with pytest.raises(SafetyError, match=r"stuck"):
            await svc.tare(50)
        return svc.supervisor.stuck_latched

    svc, tap, latched = _run(script)
    assert latched == {CELL}
    assert "TARE_FAILED" in tap.codes() and "TARE" not in tap.codes()
    assert svc.supervisor.holding and "LOAD_CELL_STUCK" in svc.supervisor.reasons


# ------------------------------------------------------------------ saturation


def test_saturation_holds_and_invalidates_the_estimate_while_saturated():
    """Row "saturation": the first saturated sample holds; invalid while saturated only."""

    async def script(svc, b, tap):
        r: dict[str, Any] = {}
        b.emulator.inject("saturate", CELL)
        await tap.until(lambda: "SATURATION" in tap.codes())
        idx, text = tap.event("SATURATION")
        r["idx"], r["text"] = idx, text
        n = tap.n
        await tap.until(lambda: tap.n > n + 40)  # longer than the stuck window
        r["valid_while"] = tap.valid[idx : n + 40]
        b.emulator.inject("clear")
        n = tap.n  # samples in flight still saturated: from the first one off the rail

        def back() -> int | None:
            off = [i for i in range(n, tap.n) if tap.counts[i][CELL] != 4095]
            return off[0] if off and tap.n > off[0] + 40 else None

        await tap.until(lambda: back() is not None)
        r["valid_after"] = tap.valid[back() :]
        r["holding"] = svc.supervisor.holding
        r["reset"] = svc.supervisor.reset(svc.clock()).text
        return r

    _svc, tap, r = _run(script)
    c = np.array([x[CELL] for x in tap.counts])
    first = int(np.flatnonzero(c == 4095)[0])
    assert r["idx"] == first  # detected on the saturated sample itself: 0 samples
    assert f"[{CELL}]" in r["text"] and "held" in r["text"]
    assert not any(r["valid_while"]) and all(r["valid_after"])
    assert r["holding"] and "hold cleared" in r["reset"]
    assert "LOAD_CELL_STUCK" not in tap.codes()  # a cell at the rail is not "stuck"
    print(f"\nsaturation: held on the first saturated sample (+{r['idx'] - first})")


# ------------------------------------------------------------------ gaps and stalls


@pytest.mark.realtime
def test_a_sample_gap_holds_on_the_first_sample_after_the_loss():
    async def script(svc, b, tap):
        start = b.emulator.seq + 20
        b.emulator.drop_samples(range(start, start + 5))
        mine = f"before seq {start + 5}"
        await tap.until(lambda: any(mine in t for _i, _c, t in tap.events))
        return start, b.state

    svc, tap, (start, state) = _run(script)
    mine = f"before seq {start + 5}"
    idx, text = next((i, t) for i, c, t in tap.events if c == "SAMPLE_GAP" and mine in t)
    assert tap.seqs[idx] == start + 5 and tap.seqs[idx - 1] == start - 1
    assert "5 sample(s) missing" in text and "held" in text
    assert state is not LifecycleState.ENABLED and "SAMPLE_GAP" in svc.supervisor.reasons
    assert all(tap.valid[idx - 10 :])  # a gap does not invalidate the estimate
    print(f"\ngap: held on the first sample after the loss (seq {tap.seqs[idx]}): {text}")


@pytest.mark.realtime
def test_a_stall_before_arrival_holds_on_the_first_sample_after_it():
    """Row "stale samples": the host's receive stamps jump by 5 s (a stall of the host, by
    the backend's clock) after a known sample; the stale rule (2 s here) fires on the first
    sample stamped after the jump."""
    skew = {"ns": 0, "from_index": None}

    def backend_clock() -> int:
        return time.monotonic_ns() + skew["ns"]

    async def script(svc, b, tap):
        def jump(i: int) -> None:
            if skew["from_index"] is None and i >= 120:
                skew["ns"] = 5_000_000_000
                skew["from_index"] = i

        tap.on_sample = jump
        await tap.until(lambda: "STALE_SAMPLES" in tap.codes())
        return b.state

    # the loop's overrun budget above the jump: samples stamped before it and processed
    # after it are 5 s old by the loop's clock, which is the overrun rule's case, not this
    svc, tap, state = _run(
        script, backend_clock=backend_clock, bend=False, supervisor={"overrun_budget_s": 10.0}
    )
    idx, text = tap.event("STALE_SAMPLES")
    # samples already stamped when the clock jumped are published before the first stale one
    assert skew["from_index"] < idx
    first_late = 1 + int(np.flatnonzero(np.diff(tap.stamps) > 2_000_000_000)[0])
    assert idx == first_late  # held on the first sample after the silence: 0 samples
    assert text.startswith("no sample for 50"), tap.events
    # it holds: named in the hold's reasons (the text says "held" only for the first hold:
    # at the straight pose the estimate may already have held, ESTIMATE_INVALID)
    assert "STALE_SAMPLES" in svc.supervisor.reasons and svc.supervisor.holding
    assert state is not LifecycleState.ENABLED
    assert tap.codes().count("STALE_SAMPLES") == 1 and "LOOP_OVERRUN" not in tap.codes()
    print(f"\nstale: held {idx - first_late} samples after the first late one: {text}")


# ------------------------------------------------------------------ the loop falls behind


@pytest.mark.realtime
def test_a_late_loop_holds_on_the_first_sample_older_than_the_budget_on_the_rig():
    """Row "overrun loop": from a known sample on, the loop's clock runs 5 s ahead of the
    stamps (a loop 5 s behind the stream); the rule (budget 1 s here) holds on the very
    next sample the loop supervises, and the running move is aborted."""
    lag = {"ns": 0, "at": None}

    def service_clock() -> int:
        return time.monotonic_ns() + lag["ns"]

    async def script(svc, b, tap):
        moving = {"on": False, "from": 0}

        def late(i: int) -> None:
            if lag["at"] is None and moving["on"] and i >= moving["from"] + 5:
                lag["ns"], lag["at"] = 5_000_000_000, i

        tap.on_sample = late
        move = asyncio.create_task(svc.move_to(np.radians(PSI_DEG) + 0.05, duration_s=2.0))
        moving["from"], moving["on"] = tap.n, True
        with pytest.raises(SafetyError, match="aborted"):
            await move
        sent = b.stats.setpoints_sent
        n = tap.n
        await tap.until(lambda: tap.n > n + 20)
        return b.state, sent, b.stats.setpoints_sent

    _svc, tap, (state, sent_at_abort, sent_later) = _run(
        script, service_clock=service_clock, supervisor={"overrun_budget_s": 1.0}
    )
    idx, text = tap.event("LOOP_OVERRUN")
    assert idx == lag["at"] + 1  # the first sample supervised on the late clock: 0 samples
    assert "budget 1000 ms" in text and "ms old" in text and "held" in text
    age_ms = float(text.split(" was ")[1].split(" ms")[0])
    assert 5000 <= age_ms < 5000 + 2000
    assert state is not LifecycleState.ENABLED and sent_later == sent_at_abort
    print(f"\noverrun (rig): held {idx - lag['at'] - 1} samples after the first late: {text}")


class ScriptedBackend:
    """Just enough of a Backend for the loop and a planned move, with synthetic time.

    Sample k is stamped at k ms. The loop's clock is advanced here, once per sample the
    loop takes: ``now = max(now + cost_ns(k), stamp_k)``, i.e. a loop whose cycle costs
    ``cost_ns`` and which waits for the next sample when it is ahead. From ``slow_from``
    on, a cycle costs more than the sample period: the loop falls behind steadily.
    """

    url = "scripted://"

    def __init__(self, n_samples: int, slow_from: int, slow_cost_ns: int) -> None:
        self.config = BackendConfig()
        self.calibration = self.config.calibration
        self.n_channels = 9
        self.state = LifecycleState.ENABLED
        self.device = SimpleNamespace(positions_m=(0.0,) * 9)
        self.last_setpoints_m: tuple[float, ...] = (0.0,) * 9
        self.pending_samples = 0
        self.n_samples, self.slow_from, self.slow_cost_ns = n_samples, slow_from, slow_cost_ns
        self.k = -1
        self.now_ns = 0
        self.setpoints: list[int] = []  # index of the sample whose cycle sent each setpoint
        self.disabled_at: int | None = None
        self.service: AcquisitionService | None = None
        self._zero = np.zeros(9)
        self._counts = np.full(9, 2048, dtype=np.int64)
        self._status = np.zeros(9, dtype=np.uint8)

    def clock(self) -> int:
        return self.now_ns

    async def read_sample(self) -> Sample:
        self.k += 1
        k = self.k
        if k >= self.n_samples:
            assert self.service is not None
            self.service.stop()
        cost = self.slow_cost_ns if k >= self.slow_from else 500_000
        stamp = k * 1_000_000
        self.now_ns = max(self.now_ns + cost, stamp)
        await asyncio.sleep(0)
        return Sample(stamp, k % 65536, self._counts, self._zero, self._status, 0, ())

    def setpoint_due(self, t_ns: int | None = None) -> bool:
        return True

    async def write_setpoints(self, positions_m, *, t_ns=None, final=False) -> bool:
        self.setpoints.append(self.k)
        self.last_setpoints_m = tuple(float(x) for x in positions_m)
        return True

    async def disable(self) -> None:
        self.state = LifecycleState.CONNECTED
        self.disabled_at = self.k


@pytest.mark.parametrize("slow_cost_ms", [1.5, 3.0])
def test_a_loop_that_falls_behind_holds_within_the_budget(slow_cost_ms):
    """Row "overrun loop", gradual: from sample 200 each cycle costs 1.5 (3) ms for a 1 ms
    stream, so every sample waits 0.5 (2) ms longer than the one before. The hold comes on
    the first sample older than the default budget (50 ms); no setpoint is sent from it or
    later."""
    sup = Supervisor()  # the default budget
    budget_ms = sup.config.overrun_budget_s * 1e3
    b = ScriptedBackend(n_samples=600, slow_from=200, slow_cost_ns=int(slow_cost_ms * 1e6))

    async def main() -> Any:
        svc = AcquisitionService(b, MODEL, [], supervisor=sup, clock_ns=b.clock)  # type: ignore[arg-type]
        b.service = svc
        loop = asyncio.create_task(svc.run(None))
        await asyncio.sleep(0)
        move = asyncio.create_task(svc.move_to(np.radians(PSI_DEG), duration_s=3.0))
        with pytest.raises(SafetyError, match="aborted"):
            await move
        return await loop, svc

    stats, _svc = asyncio.run(main())
    ages_ms = np.maximum(
        0.0, (np.arange(600) - 200 + 1) * (slow_cost_ms - 1.0)
    )  # age of sample k in the scripted loop (the cycle before the slow ones: 0.5 ms ahead)
    first_over = int(np.flatnonzero(ages_ms > budget_ms)[0])
    assert sup.reasons == ["LOOP_OVERRUN"]
    assert b.disabled_at == first_over  # held on the first sample over the budget
    assert b.setpoints and max(b.setpoints) < first_over  # no setpoint from it or later
    lag_start = 200
    behind_ms = first_over - lag_start  # board-ms from the first late sample to the hold
    # bound: budget / (cycle cost - period) samples after the loop starts to fall behind
    assert behind_ms <= budget_ms / (slow_cost_ms - 1.0) + 1
    assert stats.samples == 601
    print(f"\noverrun ({slow_cost_ms} ms cycles): held {behind_ms} samples after the first late")


# ------------------------------------------------------------------ over-force


def test_a_backbone_force_over_the_teleop_hard_limit_holds_after_hard_limit_samples():
    """Row "over-force": the service itself has no force rule; the teleop controller (the
    service's control hook) faults after ``hard_limit_samples`` (3) consecutive samples with
    a backbone force over ``force_hard_limit_n``, and the service latches a hold. The limit
    is set 0.05 N above the forces at rest here, and a 20 g weight is hung on the probe."""
    from dataclasses import replace

    from continuum_wrench.teleop.config import TeleopConfig
    from continuum_wrench.teleop.controller import TeleopController
    from continuum_wrench.teleop.link import LinkReceiver

    key = bytes(range(32))

    async def script(svc, b, tap):
        n = tap.n
        await tap.until(lambda: tap.n > n + 50)
        limit = float(np.abs(np.array(tap.forces[n:])).max()) + 0.05
        base = TeleopConfig()
        cfg = replace(base, safety=replace(base.safety, force_hard_limit_n=limit))
        rx = LinkReceiver(key, cfg.link, cfg.safety)
        svc.attach_controller(TeleopController(MODEL, b.config.limits, key, rx, None, cfg))
        b.simulator.set_loads(
            [{"kind": "weight", "mass_g": 20.0, "direction": [1.0, 0.0, 0.0],
              "probe_length_m": 0.025}]
        )  # fmt: skip
        await tap.until(lambda: "TELEOP_FORCE_HARD_LIMIT" in tap.codes())
        return limit, cfg.safety.hard_limit_samples, b.state

    svc, tap, (limit, samples, state) = _run(script)
    idx, text = tap.event("TELEOP_FORCE_HARD_LIMIT")
    trigger = idx + 1  # a controller's fault is published within its cycle, before its sample
    over = np.abs(np.array(tap.forces)).max(axis=1) > limit
    first = next(i for i in range(len(over) - samples + 1) if over[i : i + samples].all())
    assert trigger == first + samples - 1  # the 3rd consecutive sample over the limit
    assert f"for {samples} samples" in text
    assert svc.supervisor.holding and "TELEOP_FORCE_HARD_LIMIT" in svc.supervisor.reasons
    assert state is not LifecycleState.ENABLED
    print(f"\nover-force: held on sample {trigger - first + 1} over the limit: {text}")


def test_a_tare_needs_motion_disabled_and_a_cancelled_tare_changes_nothing():
    """The cells are not zeroed while something could move the robot; a tare nobody waits
    for any more leaves the calibration as it was and frees the service."""

    async def script(svc, b, tap):
        r: dict[str, Any] = {}
        with pytest.raises(SafetyError, match="motion is enabled"):
            await svc.tare(20)  # the harness enabled motion
        await b.disable()
        before = b.calibration
        task = asyncio.create_task(svc.tare(10_000))  # ten seconds of samples
        n = tap.n
        await tap.until(lambda: tap.n > n + 20)
        r["taring"] = svc.taring
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        n = tap.n
        await tap.until(lambda: tap.n > n + 20)
        r["taring_after"] = svc.taring
        r["unchanged"] = b.calibration is before
        r["tare"] = await svc.tare(20)  # the service is free again
        return r

    _svc, tap, r = _run(script, bend=False)
    assert r["taring"] and not r["taring_after"] and r["unchanged"]
    assert "TARE" in tap.codes()
