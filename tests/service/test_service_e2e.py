"""End to end: the service on the simulated rig, recording, replay, view, shutdown, sinks.

The simulated board runs in its own process (the sim:// default), but CI machines are small
and busy, so the runs are short, the device samples at 500 Hz and the scenario relaxes the
watchdogs (device host-heartbeat timeout and the supervisor's stale rule 2 s instead of
50 ms, its loop-overrun budget 2 s instead of 20 ms): a VM stall of a few tens of ms must
not abort the move these tests rely on.
Nothing here asserts on wall-clock time.

Accuracy test (``test_weight_step_matches_the_truth``): the truth plant has gravity and
friction; its kinematics are the ideal ones (``corrected = false``) because the
corrected-kinematics truth jumps to a finite bend (about 7 deg) for sub-micron actuator
displacements at the straight pose, which saturates load cells 1-2 at the start of every
move. (e2472a6 since made the correction smooth near straight; the corrected truth has
not been re-measured with this test, so it keeps the ideal one.) The estimator is the
uncalibrated Table II model, so its
absolute estimate carries the robot's own gravity load (about -10 g along x and -14 g
along z at this pose); the CHANGE when a 25 g weight is hung on the probe cancels it.
What does not cancel is stiction (each backbone reading sticks within +-0.45 gram-force
until the true force moves further; before and after: twice that), the cells' gain
errors and noise. The tolerance is eq. (22) at the pose for that per-channel error:
recorded bound (for 0.5 g per cell) x 2 x 0.45 / 0.5, about 1.6 g, plus 3 sigma of the
0.5 % gain error on the step (0.4 g) and 4 standard errors of the means. Measured errors
of the change: 0.05 to 1.1 g (the spread is the stiction history of the move).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from continuum_wrench.daq.replay import ReplayOptions, replay
from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.logging import open_recording, recover

G0 = 9.80665
MASS_G = 25.0
MOVE_S = 2.5
LOAD_START_S = MOVE_S + 2.0
DURATION_S = LOAD_START_S + 1.6
FRICTION_STATIC_N = 0.45e-3 * G0  # the plant's default stiction band per backbone
TAU_ERROR_N = 0.5e-3 * G0  # per-channel error behind the recorded eq. (22) bound
PSI_DEG = [70.0, -45.0, 60.0, 0.0, 50.0, 150.0]

SCENARIO = {
    "plant": {"corrected": False},
    "device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002},
    "load": [
        {
            "kind": "weight",
            "mass_g": MASS_G,
            "direction": [1.0, 0.0, 0.0],
            "probe_length_m": 0.025,
            "start_s": LOAD_START_S,
        }
    ],
}
#: sim-only: the device and the stale rule tolerate the in-process simulator's stalls
LIGHT = {"device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002}}

PER_SAMPLE = (
    "/loadcell/raw",
    "/backbone/state",
    "/robot/configuration",
    "/wrench/estimate",
    "/wrench/estimate/quality",
    "/sim/truth/wrench",
    "/timing",
)

SRC = str(Path(__file__).resolve().parents[2] / "src")
# before any run has pinned this thread (None: no affinity calls on this platform)
CPUS_AT_IMPORT = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None


def _supervisor() -> Supervisor:
    # the loop-overrun budget too: a loop that falls behind for a moment on a busy CI
    # machine must not abort the move these tests rely on (tests/daq measures the rules)
    return Supervisor(SupervisorConfig(stale_after_s=2.0, overrun_budget_s=2.0))


def _run(**kw) -> dict:
    kw.setdefault("supervisor", _supervisor())
    kw.setdefault("status", False)
    return asyncio.run(run_service(RunOptions(**kw)))


@pytest.fixture(scope="module", params=["sim://", "sim+serial://"])
def weighed(request, tmp_path_factory):
    """One run per backend: move to a bent pose, hang 25 g on the probe, record + view."""
    d = tmp_path_factory.mktemp(request.param.split(":")[0].replace("+", "_"))
    rec, view, stats = d / "run.mcap", d / "view.rrd", d / "stats.json"
    summary = _run(
        backend_url=request.param,
        record_path=rec,
        save_view_path=view if request.param == "sim://" else None,
        stats_json_path=stats,
        duration_s=DURATION_S,
        psi_deg=PSI_DEG,
        move_duration_s=MOVE_S,
        scenario=SCENARIO,
    )
    return request.param, summary, rec, view, stats


@pytest.mark.slow
def test_every_topic_is_recorded_once_per_sample(weighed):
    url, summary, rec, _view, stats = weighed
    assert summary["move_error"] is None, summary
    assert not summary["holding"], summary["hold_reasons"]
    assert summary["samples"] > 1000
    assert summary["sink_drops"] == 0
    assert json.loads(stats.read_text())["samples"] == summary["samples"]
    wire = summary["wire_latency_us"]
    # CAN frames carry the bus's receive time (the wait is included); on the virtual clock a
    # wall-clock receive time means nothing (tests/sim_devices checks it on real time)
    if url == "sim://" and summary["clock"] == "real":
        assert set(wire) >= {"p50", "p99", "max"}
        assert wire["p50"] >= summary["latency_us"]["p50"]
    else:
        assert wire is None
    with open_recording(rec) as r:
        assert r.complete
        counts = r.counts
        codes = [x["code"] for _t, _s, x in r.iter(topics=["/events"])]
        info = r.info
    for topic in PER_SAMPLE:
        assert counts[topic] == summary["samples"], (topic, counts)
    assert counts["/events"] == summary["events"] == len(codes)
    assert codes[0] == "START" and codes[-1] == "STOP" and "MOVE" in codes
    assert "[[segment]]" in info.robot_config_toml or "[robot]" in info.robot_config_toml
    assert "[load_cells]" in info.calibration_toml
    assert info.run_params["backend"] == url

    # the plain mcap reader (ROS 2 decoder) sees the same counts and decodes the wrench
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(rec, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        plain = Counter(ch.topic for _s, ch, _m in reader.iter_messages())
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first = next(reader.iter_decoded_messages(topics=["/wrench/estimate"]))
    assert {t: plain[t] for t in PER_SAMPLE} == {t: counts[t] for t in PER_SAMPLE}
    assert first.schema.name == "geometry_msgs/msg/WrenchStamped"
    assert first.decoded_message.header.frame_id == "wrench_point"


@pytest.mark.slow
def test_the_loop_ran_on_a_cpu_of_its_own_and_the_process_got_its_cpus_back(weighed):
    _url, summary, *_ = weighed
    if CPUS_AT_IMPORT is None:
        assert summary["loop_cpu"] is None
        return
    want = max(CPUS_AT_IMPORT) if len(CPUS_AT_IMPORT) >= 2 else None
    assert summary["loop_cpu"] == want
    assert os.sched_getaffinity(0) == CPUS_AT_IMPORT  # the pinned thread got them back


@pytest.mark.slow
def test_weight_step_matches_the_truth(weighed):
    """Change of the estimate when the weight is hung vs the applied force (module doc)."""
    _url, summary, rec, _view, _stats = weighed
    t0 = summary["scenario_t0_ns"]
    with open_recording(rec) as r:
        est = [(s, x["force_n"]) for _t, s, x in r.iter(topics=["/wrench/estimate"])]
        qual = [x for _t, _s, x in r.iter(topics=["/wrench/estimate/quality"])]
        truth = [x["force_n"] for _t, _s, x in r.iter(topics=["/sim/truth/wrench"])]
        pos = np.array([x["position"] for _t, _s, x in r.iter(topics=["/backbone/state"])])
    t = (np.array([s for s, _ in est]) - t0) * 1e-9
    f = np.array([v for _, v in est])
    # windows at rest: the loop may run behind, so find the end of the move in the data
    moved = np.flatnonzero(np.any(pos != pos[-1], axis=1))
    t_rest = t[moved[-1] + 1] if moved.size else t[0]
    assert t_rest < LOAD_START_S - 0.5, ("still moving", t_rest)
    before = (t > max(LOAD_START_S - 1.0, t_rest + 0.2)) & (t < LOAD_START_S - 0.05)
    # a sample's host stamp is at most the emulator's catch-up limit (0.5 s) later than the
    # plant time it was made at: start the after-window past it
    after = (t > LOAD_START_S + 0.6) & (t < LOAD_START_S + 1.5)
    assert before.sum() > 100 and after.sum() > 200, (before.sum(), after.sum())
    valid = np.array([q["valid"] for q in qual])
    assert valid[before].all() and valid[after].all()
    applied = MASS_G * 1e-3 * G0 * np.array([1.0, 0.0, 0.0])
    assert np.allclose(truth[-1], applied, atol=1e-9)  # the plant's own truth agrees
    step = f[after].mean(0) - f[before].mean(0)
    err_n = float(np.linalg.norm(step - applied))
    # eq. (22) at this pose for the errors the simulated cells carry on a CHANGE: stiction
    # (each reading may stick anywhere within +-friction_static, before and after: 2x),
    # the per-channel gain error (0.5 % std, 3 sigma of the step) and the noise of the means
    bound_n = float(np.mean([q["force_bound_n"] for q in qual[-200:]]))
    noise_se = f[before].std(0).max() / np.sqrt(before.sum())
    tol_n = bound_n * 2 * FRICTION_STATIC_N / TAU_ERROR_N + 3 * 0.005 * MASS_G * 1e-3 * G0
    tol_n += 4 * noise_se
    assert err_n < tol_n, (step / G0 * 1e3, err_n / G0 * 1e3, tol_n / G0 * 1e3)
    # per-sample scatter at rest stays within the eq. (22) bound the noise implies
    bound = np.array([q["force_bound_n"] for q in qual])[before]
    scatter = np.linalg.norm(f[before] - f[before].mean(0), axis=1)
    assert np.percentile(scatter, 95) < bound.mean()


@pytest.mark.slow
def test_replay_is_bit_exact(weighed, tmp_path):
    _url, summary, rec, _view, _stats = weighed
    out = tmp_path / "re.mcap"
    s = replay(ReplayOptions(rec, out_path=out, progress=False))
    assert s["samples"] == summary["samples"] and s["unpaired"] == 0
    assert s["compared"] == s["samples"] == s["bit_exact"] == s["forces_equal_recorded"]
    with open_recording(rec) as a, open_recording(out) as b:
        for topic in ("/wrench/estimate", "/wrench/estimate/quality", "/loadcell/raw"):
            orig = [m.data for m in a.iter_raw(topics=[topic])]
            again = [m.data for m in b.iter_raw(topics=[topic])]
            assert orig == again, topic
        assert b.info.calibration_toml == a.info.calibration_toml


@pytest.mark.slow
def test_replay_with_another_calibration_changes_the_estimate(weighed, tmp_path):
    _url, _summary, rec, _view, _stats = weighed
    cal = tmp_path / "cal.toml"
    cal.write_text("[load_cells]\ngain_n_per_count = 0.0051\n")
    s = replay(ReplayOptions(rec, calibration_path=cal, out_path=tmp_path / "re.mcap"))
    assert s["samples"] > 0 and s["bit_exact"] < s["compared"] and s["max_abs_diff"] > 0


@pytest.mark.slow
def test_saved_view_has_the_force_series_and_the_3d_robot(weighed):
    url, _summary, _rec, view, _stats = weighed
    if url != "sim://":
        pytest.skip("the view is saved by the sim:// run only")
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    ents: dict[str, int] = {}
    for ch in RrdReader(str(view)).stream():
        ents[ch.entity_path] = ents.get(ch.entity_path, 0) + ch.num_rows
    for e in (
        "/force/components",
        "/force/bound",
        "/force/truth",
        "/moment/components",
        "/backbone/effort",
        "/quality/chi",
        "/robot/backbones",
        "/robot/end_disk",
        "/robot/wrench",
    ):
        assert ents.get(e, 0) > 0, (e, sorted(ents))


# ------------------------------------------------------------------ sinks that misbehave


class _Raising:
    def __init__(self) -> None:
        self.calls = 0

    def publish(self, topic, stamp_ns, record):
        self.calls += 1
        raise RuntimeError("sink broke")

    def close(self):
        pass


class _Blocking:
    def __init__(self) -> None:
        self.release = threading.Event()

    def publish(self, topic, stamp_ns, record):
        self.release.wait()

    def close(self):
        pass


def test_failing_and_blocking_sinks_do_not_stop_the_loop_or_lose_the_recording(tmp_path):
    raising, blocking = _Raising(), _Blocking()
    rec = tmp_path / "run.mcap"
    try:
        s = _run(
            backend_url="sim://",
            record_path=rec,
            duration_s=1.5,
            scenario=LIGHT,
            extra_sinks=[raising, blocking],
        )
    finally:
        blocking.release.set()
    by_name = {x["name"]: x for x in s["sinks"]}
    assert by_name["mcap"]["dropped"] == 0 and by_name["mcap"]["errors"] == 0
    assert by_name["extra0"]["errors"] == raising.calls > 0
    # the blocked sink's queue is abandoned at close (after its timeout): counted as drops
    assert by_name["extra1"]["dropped"] > 0 and by_name["extra1"]["written"] == 0
    assert s["sink_drops"] == sum(x["dropped"] for x in s["sinks"])
    with open_recording(rec) as r:
        counts = r.counts
        codes = [x["code"] for _t, _s, x in r.iter(topics=["/events"])]
    for topic in PER_SAMPLE[:-2]:
        assert counts[topic] == s["samples"], (topic, counts)
    assert "SINK_ERROR" in codes and codes[-1] == "STOP"


# ------------------------------------------------------------------ real processes


def _spawn(tmp_path: Path, rec: Path, *extra: str) -> subprocess.Popen:
    scen = tmp_path / "light.toml"
    scen.write_text("[device]\nhost_heartbeat_timeout_s = 2.0\nsample_period_s = 0.002\n")
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [
        sys.executable,
        "-m",
        "continuum_wrench",
        "run",
        "--backend",
        "sim://",
        "--scenario",
        str(scen),
        "--record",
        str(rec),
        *extra,
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)


def _wait_for_bytes(proc: subprocess.Popen, path: Path, n: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"run exited early: {proc.communicate()}")
        if path.exists() and path.stat().st_size >= n:
            return
        time.sleep(0.05)  # the poll interval of this bounded wait
    proc.kill()
    raise AssertionError(f"{path} did not reach {n} bytes")


def test_sigterm_shuts_down_cleanly(tmp_path):
    rec, stats = tmp_path / "run.mcap", tmp_path / "stats.json"
    proc = _spawn(tmp_path, rec, "--stats-json", str(stats))
    _wait_for_bytes(proc, rec, 40_000)  # a few chunks are on disk: the loop is running
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err.decode()
    assert b"Traceback" not in err
    summary = json.loads(stats.read_text())
    with open_recording(rec) as r:
        assert r.complete
        codes = [x["code"] for _t, _s, x in r.iter(topics=["/events"])]
        counts = r.counts
    assert codes[0] == "START" and codes[-1] == "STOP"
    assert counts["/wrench/estimate"] == counts["/loadcell/raw"] == summary["samples"]
    assert json.loads(out.decode().strip().splitlines()[-1])["samples"] == summary["samples"]


@pytest.mark.slow
def test_recover_after_sigkill(tmp_path):
    rec, fixed = tmp_path / "run.mcap", tmp_path / "fixed.mcap"
    proc = _spawn(tmp_path, rec)
    _wait_for_bytes(proc, rec, 120_000)
    proc.kill()
    proc.wait(timeout=30)
    report = recover(rec, fixed)
    assert not report.was_complete and report.total_messages > 0
    with open_recording(fixed) as r:
        assert r.complete
        counts = r.counts
        assert "[load_cells]" in r.info.calibration_toml
    assert counts["/loadcell/raw"] > 0 and counts["/wrench/estimate"] > 0
    # the recovered file replays (its attachments survived)
    s = replay(ReplayOptions(fixed, progress=False))
    assert s["samples"] > 0 and s["bit_exact"] == s["compared"]


def _limit_file_size() -> None:
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG)
    resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))


@pytest.mark.slow
def test_a_recording_write_error_is_an_event_and_holds_motion(tmp_path):
    rec, stats = tmp_path / "run.mcap", tmp_path / "stats.json"
    scen = tmp_path / "light.toml"
    scen.write_text("[device]\nhost_heartbeat_timeout_s = 2.0\nsample_period_s = 0.002\n")
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [
        sys.executable, "-m", "continuum_wrench", "run", "--backend", "sim://",
        "--scenario", str(scen), "--record", str(rec), "--stats-json", str(stats),
        "--duration", "3", "--stale-after-s", "2",
    ]  # fmt: skip
    proc = subprocess.run(
        cmd, capture_output=True, env=env, timeout=120, preexec_fn=_limit_file_size
    )
    # the loop ran to the end, and the run says it failed: the recording is incomplete
    assert proc.returncode == 3, proc.stderr.decode()
    err = proc.stderr.decode().strip().splitlines()
    assert len(err) == 1 and "RECORDING_FAILED" in err[0], err
    summary = json.loads(stats.read_text())
    assert "RECORDING_FAILED" in summary["hold_reasons"] and summary["faults"] >= 1
    assert "RECORDING_FAILED" in summary["failure"]
    mcap = next(s for s in summary["sinks"] if s["name"] == "mcap")
    assert mcap["failed"] and mcap["dropped"] > 0  # counted, not silent
    # what reached the disk stays readable
    fixed = tmp_path / "fixed.mcap"
    report = recover(rec, fixed)
    assert report.total_messages > 0


def test_a_short_move_ends_on_the_goal_whatever_the_setpoint_slot():
    """The last setpoint of a move goes out even between the link's 250 Hz slots: after
    the shortest move the limits allow, the encoders read the goal's counts."""
    from continuum_wrench.estimation import RobotModel

    goal_deg = [88.0, -45.0, 89.0, 0.0, 88.5, 150.0]
    seen: dict = {}

    def on_start(service):
        seen["service"] = service  # read after the run: the move takes about 0.05 s of 2 s

    # the board's 50 ms watchdog is not under test here: a loaded CI machine tripped it
    relaxed = {"device": {"host_heartbeat_timeout_s": 2.0}}
    summary = _run(
        backend_url="sim://", duration_s=2.0, psi_deg=goal_deg, on_start=on_start,
        scenario=relaxed,
    )  # fmt: skip
    assert summary["move_error"] is None
    backend = seen["service"].backend  # the last actuator feedback it heard, at the run's end
    enc = backend.calibration.encoder
    goal_q = RobotModel.reference().joint_values(np.radians(goal_deg))
    assert enc.to_counts(backend.device.positions_m) == enc.to_counts(goal_q)
