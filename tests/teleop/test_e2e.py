"""End to end on the simulated rig: a scripted master over UDP, the service, the recording.

The simulated rig runs in this process and competes with the loop for the GIL, so (as in
tests/service) the device samples at 500 Hz, its host-heartbeat watchdog and the
supervisor's stale rule are relaxed to 2 s, and so are the master link's rules (command
timeout 5 s instead of 20 ms, staleness 5 s, link timeout 10 s): on a loaded 2-core
machine the loop was measured up to 1.7 s behind the wall clock, and a datagram counts as
received when the loop reads it. The strict rules are measured in cycles in
test_controller.py and test_link.py. Nothing asserts on wall-clock time.

Tracking is measured as *path* error: the distance of every recorded tip position (from
the measured actuator positions, and the plant's own truth) to the commanded path (the
recorded targets), which does not depend on how far the loop runs behind; and the rest
error at the end of the final hold. Tolerances (documented in docs/teleop.md): 0.3 mm of
path error (a lag of 1 mm along a 3 mm circle cuts 0.17 mm; the actuators' 5 um backlash),
0.1 mm at rest.

Force feedback: the truth plant has no gravity and ideal kinematics (the estimator's
model), so the wrench the master receives is the estimate of the scenario's load plus the
estimator's bias at the pose (load-cell gain and offset errors on the elastic forces of
the bent backbones, stiction). A wrench is hung at rest and the CHANGE of the force the
master receives is compared with the truth, within the eq. (22) bound scaled as in
tests/service (stiction 2 x 0.45 g per cell instead of 0.5 g), plus 3 sigma of the cells'
0.5 % gain error on the step, plus 4 standard errors of the means.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from continuum_wrench.daq.runner import RunOptions
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.logging import open_recording
from continuum_wrench.teleop.client import MasterClient
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.master import play_script
from continuum_wrench.teleop.protocol import encode_command, load_key, write_key
from continuum_wrench.teleop.runner import TeleopOptions, run_teleop
from continuum_wrench.teleop.safety import State
from continuum_wrench.teleop.script import MasterScript
from tests.waiting import wait_until

G0 = 9.80665
PSI_DEG = [70.0, -45.0, 60.0, 0.0, 50.0, 150.0]
LOAD = [0.12, -0.06, 0.04, 0.0, 0.0, 0.0]  # N on the end disk, {b1}
FRICTION_STATIC_N = 0.45e-3 * G0
TAU_ERROR_N = 0.5e-3 * G0
SCENARIO = {
    "plant": {"corrected": False, "gravity": False},
    "device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002},
}
CONFIG = TeleopConfig.from_mapping(
    {
        "link": {"listen": "127.0.0.1:0", "link_timeout_s": 10.0, "staleness_limit_s": 5.0},
        "safety": {"command_timeout_s": 5.0},
    }
)
R_MASTER = 0.006  # master circle radius; the tip's is position_scale x this = 3 mm
CIRCLE_S = 3.0
PHASES = [
    {"kind": "idle", "duration_s": 0.2},
    {"kind": "hold", "duration_s": 0.3},
    {"kind": "circle", "radius_m": R_MASTER, "period_s": CIRCLE_S, "turns": 1.0},
    {"kind": "hold", "duration_s": 30.0},  # ended by the loop's progress (see circle())
]
CIRCLE_END = 0.5 + CIRCLE_S
REST_S = 1.0  # at rest this long (in sample time) before the wrench is hung
AFTER_S = 1.0  # ... and this long after


def _run(tmp_path: Path, phases, during=None, stop=None, key_path=None):
    """Run teleop with a master thread playing ``phases``; ``during(session, client, res)``
    runs in another thread once the master has started; ``stop(session, res)`` ends the
    script early."""
    if key_path is None:
        key_path = tmp_path / "teleop.key"
        key = write_key(key_path)
    else:
        key = load_key(key_path)
    script = MasterScript.from_mapping({"rate_hz": 200.0, "phase": phases})
    res: dict = {}
    truth: list = []

    def on_ready(session):
        backend = session.service.backend

        def master():
            # wait for the start move and the local enable (ARMED: a press now engages)
            try:
                wait_until(
                    lambda: session.controller.state is State.ARMED,
                    "the controller to be ARMED (start move done, local enable)",
                    timeout_s=120,
                )
            except AssertionError as e:
                res["wait_error"] = str(e)
                session.service.stop()
                return
            with MasterClient(session.link.address, key) as client:
                res["t0"] = time.monotonic()
                res["t0_ns"] = time.monotonic_ns()
                res["session_id"] = client.session
                if during is not None:

                    def guarded():
                        try:
                            during(session, client, res)
                        except AssertionError as e:  # a bounded wait in it timed out
                            res["wait_error"] = str(e)
                            session.service.stop()

                    threading.Thread(target=guarded, daemon=True).start()
                res["master"] = play_script(
                    client,
                    script,
                    out=None,
                    keep_log=True,
                    stop=(lambda: stop(session, res)) if stop is not None else (lambda: False),
                )
            res["state"] = session.controller.state
            session.service.stop()

        def sampler():
            while "master" not in res and "wait_error" not in res:
                t = backend.simulator.truth()
                if t is not None and "t0" in res:
                    truth.append((time.monotonic() - res["t0"], t))
                time.sleep(0.02)  # the sampling period of the truth trace (no synchronisation)

        threading.Thread(target=master, daemon=True).start()
        threading.Thread(target=sampler, daemon=True).start()
        res["session"] = session
        res["loop"] = asyncio.get_running_loop()

    run = RunOptions(
        backend_url="sim://",
        scenario=SCENARIO,
        duration_s=60.0,
        psi_deg=PSI_DEG,
        move_duration_s=1.2,
        record_path=tmp_path / "teleop.mcap",
        supervisor=Supervisor(SupervisorConfig(stale_after_s=2.0)),
        signals=False,
        status=False,
    )
    opts = TeleopOptions(run=run, key_path=key_path, config=CONFIG, enable=True, on_ready=on_ready)
    summary = asyncio.run(run_teleop(opts))
    assert "wait_error" not in res, res["wait_error"]
    return summary, res, truth, key


def _path_error(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline ``path``."""
    a, b = path[:-1], path[1:]
    ab = b - a
    out = []
    for p in points:
        t = np.clip(
            np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30),
            0,
            1,
        )
        out.append(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
    return np.array(out)


@pytest.fixture(scope="module")
def circle(tmp_path_factory):
    """One run: engage, circle, rest, hang a wrench, rest. The loop may run behind the wall
    clock on a loaded machine, so the load is hung and the run ended by the cycles the
    controller has done, not by the master's clock."""
    tmp = tmp_path_factory.mktemp("circle")

    def hang(session, client, res):
        """Hang the wrench once the loop's own estimate has been at rest for REST_S of
        samples (within 1 g; the loop may lag the wall clock and the commanded motion)."""
        ctl, svc = session.controller, session.service
        ref, since = None, 0
        deadline = time.monotonic() + 180  # a bound against hanging, not a measurement
        while True:
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for the estimate to rest {REST_S} s")
            f, c = np.array(svc.last.force_n), ctl._cycles
            if (
                ref is None
                or np.abs(f - ref).max() > 1e-2
                or time.monotonic() - res["t0"] < CIRCLE_END
            ):
                ref, since = f, c
            elif c - since >= REST_S * 500:
                break
            time.sleep(0.002)  # the poll interval of this bounded wait
        res["f0"] = np.array(session.service.last.force_n)
        session.service.backend.simulator.set_loads([{"kind": "wrench", "wrench": LOAD}])
        res["load_cycle"] = ctl._cycles

    def stop(session, res):
        """After the loop has seen the load (its estimate moved by half of it), AFTER_S more
        of samples."""
        if "load_cycle" not in res:
            return False
        c = session.controller._cycles
        if "seen_cycle" not in res:
            moved = np.linalg.norm(np.array(session.service.last.force_n) - res["f0"])
            if moved > 0.5 * np.linalg.norm(LOAD[:3]):
                res["seen_cycle"] = c
            return False
        return c > res["seen_cycle"] + AFTER_S * 500

    summary, res, truth, _key = _run(tmp, PHASES, during=hang, stop=stop)
    with open_recording(tmp / "teleop.mcap") as rec:
        topics = (
            "/teleop/target",
            "/teleop/tip",
            "/teleop/status",
            "/events",
            "/teleop/feedback",
            "/sim/truth/wrench",
            "/wrench/estimate/quality",
        )
        data = {t: [(s, r) for _t, s, r in rec.iter(topics=[t])] for t in topics}
        # file order: each cycle publishes its /teleop/feedback before its backbone forces
        pairs, fb = [], None
        for topic, _s, r in rec.iter(topics=["/teleop/feedback", "/backbone/state"]):
            if topic == "/teleop/feedback":
                fb = r["force_n"]
            elif fb is not None:
                pairs.append((fb, r["effort"]))
                fb = None
        data["pairs"] = pairs
    return summary, res, truth, data


@pytest.mark.slow
def test_circle_is_followed_and_recorded(circle):
    summary, res, truth, data = circle
    assert summary["faults"] == 0 and not summary["holding"], summary["hold_reasons"]
    assert res["state"] is State.ENGAGED
    codes = [r["code"] for _s, r in data["/events"]]
    assert "TELEOP_ENGAGED" in codes and "LINK_SESSION" in codes
    assert "TELEOP_HOLD" not in codes and "TELEOP_FAULT" not in codes
    target = np.array([r["position_m"] for _s, r in data["/teleop/target"]])
    tip = np.array([r["position_m"] for _s, r in data["/teleop/tip"]])
    # the commanded path is the scaled master circle
    center = target[0] - np.array([0.5 * R_MASTER, 0.0, 0.0])
    radii = np.linalg.norm((target - center)[:, :2], axis=1)
    assert np.allclose(radii, 0.5 * R_MASTER, atol=1e-9) and np.ptp(target[:, 2]) < 1e-12
    assert np.ptp(target[:, 0]) > 0.99 * 2 * 0.5 * R_MASTER  # the whole circle was commanded
    err = _path_error(tip, target)
    assert err.max() < 0.3e-3, err.max()
    # the plant's own tip (truth) followed the same path, and covered it
    tt = np.array([t["tip_position_m"] for s, t in truth if 0.6 < s < CIRCLE_END + 0.5])
    terr = _path_error(tt, target)
    assert terr.max() < 0.3e-3, terr.max()
    print(f"path error: tip {err.max() * 1e3:.3f} mm, truth tip {terr.max() * 1e3:.3f} mm")
    ang = np.unwrap(np.arctan2(tt[:, 1] - center[1], tt[:, 0] - center[0]))
    assert np.ptp(ang) > 1.9 * np.pi
    # at rest at the end: on the final target
    assert np.linalg.norm(tip[-1] - target[-1]) < 0.1e-3
    assert np.linalg.norm(truth[-1][1]["tip_position_m"] - target[-1]) < 0.1e-3
    states = [r["state"] for _s, r in data["/teleop/status"]]
    assert State.ENGAGED in states and data["/teleop/feedback"]


@pytest.mark.slow
def test_force_received_by_the_master_matches_the_truth(circle):
    _summary, res, _truth, data = circle
    sent = data["/teleop/feedback"]  # every feedback datagram, stamped with its sample
    # what the master received is exactly what the loop sent (feedback seq = send order)
    log = res["master"]["feedback_log"]
    assert len(log) > 0.5 * len(sent)  # the master stops listening when its script ends
    for _t, _seq, fb in log:
        assert list(fb.force_n) == list(sent[fb.seq - 1][1]["force_n"])
    fb = np.array([f for f, _tau in data["pairs"]])  # per cycle: feedback sent, forces
    tau = np.array([t for _f, t in data["pairs"]])
    # the load is hung at rest, at once: the largest jump of the backbone forces dates it
    # (the loop may run far behind the wall clock, so no clock can)
    rest = len(tau) - int(AFTER_S * 500) - 300
    k = rest + int(np.argmax(np.linalg.norm(np.diff(tau[rest:], axis=0), axis=1))) + 1
    before, after = fb[k - 275 : k - 25], fb[k + 150 :]
    assert len(after) > 150 and len(before) == 250, (len(before), len(after))
    assert np.allclose(_truth[-1][1]["wrench"], LOAD, atol=1e-12)  # the plant's truth
    step = after.mean(axis=0) - before.mean(axis=0)
    err_n = float(np.linalg.norm(step - np.array(LOAD[:3])))
    quality = [r for _s, r in data["/wrench/estimate/quality"]]
    bound_n = float(np.mean([q["force_bound_n"] for q in quality[-300:]]))
    se = np.hypot(
        before.std(axis=0) / np.sqrt(len(before)), after.std(axis=0) / np.sqrt(len(after))
    )
    tol_n = bound_n * 2 * FRICTION_STATIC_N / TAU_ERROR_N + 3 * 0.005 * np.linalg.norm(LOAD[:3])
    tol_n += 4 * float(se.max())
    assert err_n < tol_n, (step, err_n / G0 * 1e3, tol_n / G0 * 1e3)
    print(f"feedback step error {err_n / G0 * 1e3:.2f} g (tolerance {tol_n / G0 * 1e3:.2f} g)")
    m = res["master"]
    assert all(v == 0 for v in m["feedback_drops"].values())


N_EACH = 2_500  # x 4 categories = 1e4 datagrams


@pytest.mark.slow
def test_ten_thousand_bad_datagrams_and_a_second_session_cause_no_motion(tmp_path):
    rng = np.random.default_rng(7)

    def attack(session, client, res):
        ctl = session.controller
        wait_until(lambda: ctl.state is State.ENGAGED, "the controller to engage", timeout_s=120)
        c_engaged = ctl._cycles  # settle for 150 loop cycles (0.3 s of samples at 500 Hz)
        wait_until(lambda: ctl._cycles >= c_engaged + 150, "150 loop cycles after engaging")
        backend = session.service.backend
        q0 = np.array(backend.device.positions_m)
        c0 = dict(ctl.receiver.counts)
        sock = client.sock  # any socket will do; the robot sees a datagram from somewhere
        target = session.link.address
        key = res["key"]
        now = time.time_ns
        sent = dict.fromkeys(("forged", "replayed", "stale", "malformed"), 0)
        for i in range(N_EACH):
            bogus = bytes(rng.integers(0, 256, 32, dtype=np.uint8))
            old_seq = int(rng.integers(1, max(2, client.seq - 50)))
            batch = {
                "forged": encode_command(
                    bogus, client.session, 10**9 + i, now(), 0, 1, [0.05, 0, 0, 1, 0, 0, 0]
                ),
                "replayed": encode_command(
                    key, client.session, old_seq, now(), 0, 1, [0.05, 0, 0, 1, 0, 0, 0]
                ),
                "stale": encode_command(
                    key,
                    client.session,
                    10**9 + i,
                    now() - 100 * 10**9,
                    0,
                    1,
                    [0.05, 0, 0, 1, 0, 0, 0],
                ),
                "malformed": bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)),
            }
            for cat, d in batch.items():
                sock.sendto(d, target)
                sent[cat] += 1
            if i % 25 == 24:
                time.sleep(0.005)  # pacing: about 20k datagrams/s, within the socket buffer
        # a second master with the right key
        with MasterClient(target, key) as other:
            for k in range(40):
                other.send_pose([0.05, 0.0, 0.0], deadman=k % 2 == 1)
                time.sleep(0.005)  # pacing: a master's send rate
            # the loop has read what was sent (the kernel may drop a few), then 250 more
            # cycles (0.5 s of samples) in which anything it let through would move the robot
            wait_until(
                lambda: (
                    ctl.receiver.counts.get("foreign_session", 0) - c0.get("foreign_session", 0)
                    >= 35
                    and bool(ctl.receiver.pending)
                ),
                "the loop to count the second master's datagrams as a pending foreign session",
            )
            c_read = ctl._cycles
            wait_until(lambda: ctl._cycles >= c_read + 250, "250 loop cycles after the attack")
            res["q1"] = np.array(backend.device.positions_m)
            res["counts"] = {k: ctl.receiver.counts[k] - c0.get(k, 0) for k in ctl.receiver.counts}
            res["sent"] = sent
            res["pending"] = ctl.receiver.pending[0].session if ctl.receiver.pending else None
            res["other"] = other.session
            res["state_before_accept"] = ctl.state
            fut = asyncio.run_coroutine_threadsafe(session.command("accept"), res["loop"])
            res["accept_reply"] = fut.result(timeout=10)
            for _ in range(100):  # the new session, deadman held: must not engage
                other.send_pose([0.05, 0.0, 0.0], deadman=True)
                time.sleep(0.005)  # pacing: a master's send rate
            c_sent = ctl._cycles  # the loop reads the last of them
            wait_until(lambda: ctl._cycles >= c_sent + 50, "50 loop cycles after the poses")
            res["state_after_accept"] = ctl.state
            res["session_after_accept"] = ctl.receiver.session
        res["q0"] = q0
        res["done"] = True

    def during(session, client, res):
        res["key"] = key_holder["key"]
        attack(session, client, res)

    key_holder: dict = {}
    key_path = tmp_path / "teleop.key"
    key_holder["key"] = write_key(key_path)
    phases = [{"kind": "idle", "duration_s": 0.2}, {"kind": "hold", "duration_s": 60.0}]
    summary, res, _truth, _key = _run(
        tmp_path, phases, during=during, stop=lambda s, r: "done" in r, key_path=key_path
    )
    assert res.get("done"), res
    # no motion, no crash, no fault
    assert np.abs(res["q1"] - res["q0"]).max() < 2e-6
    assert summary["faults"] == 0 and not summary["holding"]
    counts, sent = res["counts"], res["sent"]
    print("drops:", {k: counts[k] for k in sent}, "foreign:", counts["foreign_session"])
    for cat, n in sent.items():  # every one counted in its category (a few may be lost
        assert 0.95 * n <= counts[cat] <= n, (cat, counts[cat], n)  # by the kernel)
    # the second session was refused while the first was active, then accepted
    assert counts["foreign_session"] >= 35 and res["pending"] == res["other"]
    assert res["state_before_accept"] is State.ENGAGED
    assert res["accept_reply"].startswith("accept: ok")
    assert res["session_after_accept"] == res["other"]
    assert res["state_after_accept"] is State.ARMED  # re-arm needs a deadman press
    with open_recording(tmp_path / "teleop.mcap") as rec:
        codes = [r["code"] for _t, _s, r in rec.iter(topics=["/events"])]
    assert "LINK_SESSION_REFUSED" in codes and "LINK_SESSION_ACCEPTED" in codes
    assert 0 < codes.count("LINK_DROP") < 40  # rate-limited: one per category per second


def test_a_stuck_cell_is_cleared_from_the_console_by_tare_and_reset(tmp_path):
    """The operator's way out of LOAD_CELL_STUCK (latched until a re-tare)."""

    def run_cmd(res, word):
        fut = asyncio.run_coroutine_threadsafe(res["session"].command(word), res["loop"])
        return fut.result(timeout=20)

    def during(session, client, res):
        svc = session.service
        sup = svc.supervisor
        try:
            svc.backend.simulator.inject("stuck", 3)
            wait_until(lambda: sup.stuck_latched, "LOAD_CELL_STUCK to latch (25 samples)")
            res["latched"] = set(sup.stuck_latched)
            res["reset_alone"] = run_cmd(res, "reset")
            res["held_after_reset"] = sup.holding
            res["local_enable_in_hold"] = session.controller.local_enable
            res["tare_stuck"] = run_cmd(res, "tare")  # still stuck: fails, changes nothing
            svc.backend.simulator.inject("clear")
            for _ in range(20):  # samples already in flight may still show the cell frozen
                res["tare"] = run_cmd(res, "tare")
                if not res["tare"].startswith("tare: tare failed"):
                    break
            res["latched_after_tare"] = set(sup.stuck_latched)
            res["reset"] = run_cmd(res, "reset")
            res["held_at_end"] = sup.holding
        finally:
            res["done"] = True

    phases = [{"kind": "idle", "duration_s": 60.0}]
    summary, res, _truth, _key = _run(
        tmp_path, phases, during=during, stop=lambda s, r: "done" in r
    )
    assert res["latched"] == {3}
    assert res["reset_alone"].startswith("reset: ok") and res["held_after_reset"]
    assert res["local_enable_in_hold"] is False  # the hold withdrew it: a tare may run
    assert res["tare_stuck"].startswith("tare: ") and "stuck" in res["tare_stuck"]
    assert res["tare"].startswith("tare: ok") and res["latched_after_tare"] == set()
    assert res["reset"].startswith("reset: ok") and res["held_at_end"] is False
    with open_recording(tmp_path / "teleop.mcap") as rec:
        codes = [r["code"] for _t, _s, r in rec.iter(topics=["/events"])]
    for code in ("LOAD_CELL_STUCK", "TARE_FAILED", "TARE", "STUCK_CLEARED"):
        assert code in codes, (code, codes)
    assert codes.index("TARE") < codes.index("STUCK_CLEARED")
    assert summary["samples"] > 0
