"""Teleoperation at 1 kHz on ``sim://`` with recording on: controller cost, loop, latency, CPU.

Three parts, each against a baseline measured in the same run:

1. **The controller cycle** (``TeleopController.step`` alone, on a synthetic loop with
   ideal actuators and the real estimator, engaged and circling, no I/O, BLAS on one
   thread as in the service's loop): p50/p99 of the
   cycles with a motion update (250 Hz) and of the others, in us. Baselines: a numpy 6x6
   solve (``np.linalg.solve``) in this process, and the same cycle at ``--baseline-commit``
   (default dc4e1f4, the controller before issue 18 item 6; its ``src`` is taken with
   ``git archive``; ``none`` skips it). Each side runs in a subprocess, three times,
   alternately; the run with the lowest ``p50_per_cycle`` is reported.
2. **The quick start's session** (docs/teleop.md): ``run_teleop`` with the board at 1 kHz,
   an MCAP recording, the start move in 2 s, and the reference master in its own process
   playing the quick start's script (``--script quickstart``: a 6 mm circle, 4 s period,
   200 Hz; ``bench``: 3 s period at 500 Hz) for ``--seconds`` of circling. Measured on the
   wall clock (the simulated board runs on the paced clock, whose own time only slows
   when the loop is behind, so the service's ``latency_us`` reads 0 there):

   - ``loop_latency_us``: a sample read by the loop (``read_sample`` returns) -> the cycle's
     last record (``/timing``) published, as the service's ``latency_us`` but on the wall
     clock, p50/p99/max over the circling; ``loop_busy_per_sample_us``: read -> the loop
     asks for the next sample (the sinks' idle-time work and the loop's other callbacks
     included);
   - ``sample_age_at_read_us``: how long after its tick's wall time the loop read each sample
     (the paced board's pipeline of up to 8 ticks included);
   - ``wall_rate_hz``: cycles per wall second while circling (1000 when the loop keeps up);
   - ``master_to_setpoint``: a command datagram read by the loop -> the first setpoint
     computed from it returned by ``write_setpoints`` (``call``), and the first one sent on
     the link (``sent``; setpoints go out at 250 Hz);
   - ``faults``: the service's faults, and whether the session ended in FAULT;
   - ``service_cpu_core``: the service process's CPU time over the wall time of the circling
     (the board and the master are processes of their own).
   The session also runs at ``--baseline-commit`` (``--no-session-at-commit`` skips it);
   ``service_cpu_us_per_cycle`` is each one's CPU per loop cycle (service CPU core / wall
   rate), comparable when the loops ran at different rates.
3. The same service without teleop (``--no-service-baseline`` skips it): recording on,
   at rest after its start move, on the board's real clock.

    python benchmarks/bench_teleop.py [--seconds 10] [--script quickstart|bench]
        [--clock paced|real] [--baseline-commit dc4e1f4|none] [--no-session-at-commit]
        [--no-service-baseline]

``--seconds 60`` is the issue's 60 s run (targets: loop p99 <= 1 ms, master-to-setpoint
p99 <= 5 ms, 0 faults, service CPU <= 0.35 core, on a quiet machine; ``targets`` in the
JSON). The load average is reported at the start and the end.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

PSI_DEG = [70.0, -45.0, 60.0, 0.0, 50.0, 150.0]
IDLE_S = 4.5  # the service starts and moves to PSI_DEG meanwhile (the move takes 2 s)
SCRIPTS = {"quickstart": (200.0, 4.0), "bench": (500.0, 3.0)}  # rate_hz, period_s
REPO = Path(__file__).resolve().parents[1]


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float as None (JSON has no NaN)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def _pct_us(values_ns: list[int] | np.ndarray) -> dict[str, float]:
    a = np.asarray(values_ns, dtype=float) / 1e3
    if a.size == 0:
        return {"n": 0}
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


# ---------------------------------------------------------------------- 1. the cycle
CYCLE_CODE = r"""
import json, math, sys, time
import numpy as np
from continuum_wrench.actuation.limits import CommandLimits
from continuum_wrench.daq.control import ControlInput
from continuum_wrench.daq.pipeline import Estimator
from continuum_wrench.estimation import RobotModel
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.controller import TeleopController
from continuum_wrench.teleop.link import LinkReceiver
from continuum_wrench.teleop.protocol import Buttons, Mode, encode_command

def main(n):
    key = bytes(range(32))
    model = RobotModel.reference()
    cfg = TeleopConfig.from_mapping({"motion": {"control_rate_hz": 250.0}})
    rx = LinkReceiver(key, cfg.link, cfg.safety)
    clock = [10 * 10**9]
    ctl = TeleopController(model, CommandLimits.symmetric(9), key, rx, lambda d, a: None, cfg,
                           realtime_ns=lambda: clock[0])
    est = Estimator(model)
    q = model.joint_values(np.radians([70.0, -45.0, 60.0, 0.0, 50.0, 150.0]))
    tau = np.zeros(9)
    seq = [0]
    def command(p, deadman=True):
        seq[0] += 1
        data = encode_command(key, 0x1234, seq[0], clock[0], Mode.POSE,
                              Buttons.DEADMAN if deadman else 0, [*p, 1.0, 0.0, 0.0, 0.0])
        rx.receive(data, ("127.0.0.1", 50000), clock[0], clock[0])
    motion, other = [], []
    ctl.enable()
    for k in range(n + 400):
        if k == 0:
            command((0.0, 0.0, 0.0), deadman=False)
        elif k % 2 == 0:  # the master at 500 Hz: a 6 mm circle in 3 s
            a = 2 * math.pi * k / 3000
            command((0.006 * (math.cos(a) - 1), 0.006 * math.sin(a), 0.0))
        e = est(q, tau)
        inp = ControlInput(clock[0], clock[0], k % 65536, q.copy(), tau, e, False, True)
        t0 = time.perf_counter_ns()
        out = ctl.step(inp)
        dt = time.perf_counter_ns() - t0
        if out.setpoints_m is not None:
            q = np.asarray(out.setpoints_m, dtype=float).copy()
        if k >= 400:
            (motion if out.setpoints_m is not None else other).append(dt)
        clock[0] += 1_000_000
    assert ctl.state.name == "ENGAGED", ctl.state
    return motion, other

def pct(v):
    a = np.asarray(v, dtype=float) / 1e3
    p50, p99 = np.percentile(a, [50, 99])
    return {"n": int(a.size), "p50": float(p50), "p99": float(p99)}

from threadpoolctl import threadpool_limits
with threadpool_limits(limits=1):  # as the service's loop runs (AcquisitionService.run)
    motion, other = main(int(sys.argv[1]))
allc = motion + other
m, o = pct(motion), pct(other)
share = len(motion) / len(allc)
print(json.dumps({"motion_update": m, "other": o, "mean_per_cycle": float(np.mean(allc)) / 1e3,
                  "p50_per_cycle": share * m["p50"] + (1 - share) * o["p50"]}))
"""


def _cycle(src: Path, n: int) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = subprocess.run(
        [sys.executable, "-c", CYCLE_CODE, str(n)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _solve_us(n: int = 20000) -> float:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6)) + 6 * np.eye(6)
    b = np.ones(6)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        np.linalg.solve(a, b)
        ts.append(time.perf_counter_ns() - t0)
    return float(np.median(ts)) / 1e3


def bench_cycle(srcs: dict[str, Path], n: int, repeats: int = 3) -> dict[str, Any]:
    """The cycle of each source tree (``now``, ``at_COMMIT``), run alternately ``repeats``
    times (a loaded machine slows whichever runs at a bad moment); each side's run with the
    lowest ``p50_per_cycle`` (the p50s of the motion-update and the other cycles, weighted
    by their shares: robust to the preemptions that make the mean and p99 on a loaded
    machine) is kept."""
    out: dict[str, Any] = {"numpy_solve_6x6_us": _solve_us()}
    runs: dict[str, list[dict[str, Any]]] = {k: [] for k in srcs}
    for _ in range(repeats):
        for name, src in srcs.items():
            runs[name].append(_cycle(src, n))
    for name, rs in runs.items():
        out[name] = min(rs, key=lambda r: r["p50_per_cycle"])
        out[name]["p50_per_cycle_of_the_runs"] = [r["p50_per_cycle"] for r in rs]
    for name in srcs:
        if name == "now":
            continue
        base = out[name]
        out[f"motion_update_p50_ratio_{name}"] = (
            out["now"]["motion_update"]["p50"] / base["motion_update"]["p50"]
        )
        out[f"other_p50_ratio_{name}"] = out["now"]["other"]["p50"] / base["other"]["p50"]
        out[f"p50_per_cycle_ratio_{name}"] = out["now"]["p50_per_cycle"] / base["p50_per_cycle"]
    out["numpy_solve_6x6_us_after"] = _solve_us()  # again, after the subprocesses
    solve = min(out["numpy_solve_6x6_us"], out["numpy_solve_6x6_us_after"])
    out["now_p50_per_cycle_in_solves"] = out["now"]["p50_per_cycle"] / solve
    return out


@contextlib.contextmanager
def source_trees(commit: str | None) -> Iterator[dict[str, Path]]:
    """``now`` (this tree's src) and ``at_COMMIT`` (``git archive COMMIT src``)."""
    with tempfile.TemporaryDirectory() as d:
        srcs = {"now": REPO / "src"}
        if commit:
            arch = subprocess.run(
                ["git", "-C", str(REPO), "archive", commit, "src"], capture_output=True, check=True
            )
            subprocess.run(["tar", "-x", "-C", d], input=arch.stdout, check=True)
            srcs[f"at_{commit}"] = Path(d) / "src"
        yield srcs


def _session(src: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One quick-start session with ``src`` on the path (a subprocess: its own imports)."""
    cmd = [sys.executable, __file__, "--session-only", "--seconds", str(args.seconds)]
    cmd += ["--script", args.script, "--clock", args.clock]
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode != 0:  # e.g. the board not enabling in time on a loaded machine
        lines = out.stderr.strip().splitlines()
        return {"error": lines[-1] if lines else f"exit status {out.returncode}"}
    return json.loads(out.stdout)


# ---------------------------------------------------------------------- 2. the session
def _script(path: Path, seconds: float, kind: str) -> None:
    rate, period = SCRIPTS[kind]
    path.write_text(
        f"rate_hz = {rate}\n"
        f'[[phase]]\nkind = "idle"\nduration_s = {IDLE_S}\n'
        '[[phase]]\nkind = "hold"\nduration_s = 0.5\n'
        f'[[phase]]\nkind = "circle"\nradius_m = 0.006\nperiod_s = {period}\n'
        f"turns = {seconds / period}\n"
        '[[phase]]\nkind = "hold"\nduration_s = 1.0\n'
    )


def _run_options(tmp: Path, name: str, seconds: float, url: str, scenario: Any) -> Any:
    from continuum_wrench.daq.runner import RunOptions
    from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig

    return RunOptions(
        backend_url=url,
        scenario=scenario,
        duration_s=seconds,
        psi_deg=PSI_DEG,
        move_duration_s=2.0,
        record_path=tmp / f"{name}.mcap",
        supervisor=Supervisor(SupervisorConfig(stale_after_s=0.5)),
        signals=False,
        status=False,
    )


async def _teleop(tmp: Path, seconds: float, kind: str, clock: str) -> dict[str, Any]:
    from continuum_wrench.teleop.config import TeleopConfig
    from continuum_wrench.teleop.protocol import write_key
    from continuum_wrench.teleop.runner import TeleopOptions, run_teleop

    key = tmp / "bench.key"
    write_key(key)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    script = tmp / "circle.toml"
    _script(script, seconds, kind)
    lat_call: list[int] = []
    lat_sent: list[int] = []
    loop_ns: list[int] = []
    busy_ns: list[int] = []
    age_ns: list[int] = []
    mark: dict[str, Any] = {}

    def on_ready(session: Any) -> None:
        backend = session.service.backend
        ctl = session.controller
        write, read = backend.write_setpoints, backend.read_sample
        last: dict[str, Any] = {"call": None, "sent": None, "out": None}

        async def timed_write(positions: Any, **kw: Any) -> bool:
            sent = await write(positions, **kw)
            done = time.monotonic_ns()
            recv = ctl.setpoint_command_recv_ns
            if recv is not None and ctl._coupled:
                if recv != last["call"]:
                    lat_call.append(done - recv)
                    last["call"] = recv
                if sent and recv != last["sent"]:
                    lat_sent.append(done - recv)
                    last["sent"] = recv
                if "first_ns" not in mark:
                    mark.update(first_ns=done, cpu0=time.process_time(), cyc0=ctl._cycles)
                    mark.update(fb0=ctl.feedback_sent, cpu_ns=done)
                if done - mark["cpu_ns"] >= 50_000_000:  # the process's CPU clock: 20 Hz
                    mark.update(last_ns=done, cpu1=time.process_time(), cyc1=ctl._cycles)
                    mark.update(fb1=ctl.feedback_sent, cpu_ns=done)
            return sent

        class CycleEnd:
            """A sink on the loop's thread: the wall time of each cycle's last record."""

            def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
                if topic == "/timing" and last["out"] is not None and "first_ns" in mark:
                    if ctl._coupled:
                        loop_ns.append(time.monotonic_ns() - last["out"])

            def close(self) -> None:
                pass

        session.service.sinks.append(CycleEnd())

        async def timed_read(*a: Any, **kw: Any) -> Any:
            t_in = time.monotonic_ns()
            out = last["out"]
            if out is not None and "first_ns" in mark and ctl._coupled:
                busy_ns.append(t_in - out)  # the previous cycle, read -> next read asked
            sample = await read(*a, **kw)
            t_out = last["out"] = time.monotonic_ns()
            if "first_ns" in mark and ctl._coupled:
                age_ns.append(t_out - sample.stamp_ns)
            return sample

        backend.write_setpoints = timed_write
        backend.read_sample = timed_read

    config = TeleopConfig.from_mapping({"link": {"listen": f"127.0.0.1:{port}"}})
    master = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "continuum_wrench",
            "master",
            "--connect",
            f"127.0.0.1:{port}",
            "--key",
            str(key),
            "--script",
            str(script),
            "--quiet",
            "--json",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    total = IDLE_S + 0.5 + seconds + 1.0 + 1.0
    url = "sim://" if clock == "paced" else f"sim://?clock={clock}"
    opts = TeleopOptions(
        run=_run_options(tmp, "teleop", total, url, None),
        key_path=key,
        config=config,
        enable=True,
        on_ready=on_ready,
    )
    try:
        summary = await run_teleop(opts)
    finally:
        out, _ = await asyncio.to_thread(master.communicate, timeout=120)
    lines = out.strip().splitlines()
    m = json.loads(lines[-1]) if lines else {}
    span = (mark.get("last_ns", 0) - mark.get("first_ns", 0)) / 1e9
    ok = span > 0
    p99 = lambda d: d.get("p99", math.inf)  # noqa: E731
    res = {
        "samples": summary["samples"],
        "board_rate_hz": summary["rate_hz"],
        "gaps": summary["gaps"],
        "faults": summary["faults"],
        "failure": summary.get("failure"),
        "hold_reasons": summary["hold_reasons"],
        "final_state": summary["teleop"]["state"],
        "service_latency_us_on_its_clock": summary["latency_us"],
        "loop_latency_us": _pct_us(loop_ns),
        "loop_busy_per_sample_us": _pct_us(busy_ns),
        "sample_age_at_read_us": _pct_us(age_ns),
        "engaged_s": span,
        "wall_rate_hz": (mark["cyc1"] - mark["cyc0"]) / span if ok else 0.0,
        "master_to_setpoint_call_us": _pct_us(lat_call),
        "master_to_setpoint_sent_us": _pct_us(lat_sent),
        "feedback_sent_rate_hz": (mark["fb1"] - mark["fb0"]) / span if ok else 0.0,
        "feedback_received_by_master": m.get("feedback_received"),
        "master_commands_sent": m.get("commands_sent"),
        "service_cpu_core": (mark["cpu1"] - mark["cpu0"]) / span if ok else None,
        "service_cpu_fraction_whole_run": summary["cpu_fraction"],
        "sink_drops": summary["sink_drops"],
        "counters": summary["teleop"]["counters"],
    }
    res["targets"] = {
        "loop_p99_le_1ms": p99(res["loop_latency_us"]) <= 1000.0,
        "master_to_setpoint_p99_le_5ms": p99(res["master_to_setpoint_call_us"]) <= 5000.0,
        "no_faults": res["faults"] == 0 and res["final_state"] != "FAULT",
        "service_cpu_le_0.35": ok and res["service_cpu_core"] <= 0.35,
    }
    return res


def _service_baseline(tmp: Path, seconds: float) -> dict[str, Any]:
    from continuum_wrench.daq.runner import run_service

    s = asyncio.run(run_service(_run_options(tmp, "base", IDLE_S + 1.5 + seconds, "sim://", None)))
    return {
        "samples": s["samples"],
        "rate_hz": s["rate_hz"],
        "gaps": s["gaps"],
        "faults": s["faults"],
        "loop_latency_us": s["latency_us"],
        "cpu_fraction": s["cpu_fraction"],
        "hold_reasons": s["hold_reasons"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="circling time (60: the issue's)")
    ap.add_argument("--script", choices=sorted(SCRIPTS), default="quickstart")
    ap.add_argument("--clock", choices=("paced", "real"), default="paced", help="the board's")
    ap.add_argument("--baseline-commit", default="dc4e1f4", help="'none' skips it")
    ap.add_argument("--cycles", type=int, default=2000, help="controller cycles per run")
    ap.add_argument(
        "--no-session-at-commit", action="store_true", help="skip the session at the commit"
    )
    ap.add_argument("--no-service-baseline", action="store_true")
    ap.add_argument("--session-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.session_only:  # one session, its JSON (part 2, run by main in a subprocess)
        with tempfile.TemporaryDirectory() as d:
            res = asyncio.run(_teleop(Path(d), args.seconds, args.script, args.clock))
        print(json.dumps(_finite(res), allow_nan=False))
        return
    load0 = os.getloadavg()
    commit = None if args.baseline_commit == "none" else args.baseline_commit
    report: dict[str, Any] = {
        "benchmark": "teleop",
        "sample_rate_hz": 1000,
        "recording": True,
        "script": args.script,
        "board_clock": args.clock,
    }
    with source_trees(commit) as srcs:
        report["controller_cycle_us"] = bench_cycle(srcs, args.cycles)
        sessions = {"now": report.setdefault("teleop", _session(srcs["now"], args))}
        if commit and not args.no_session_at_commit:
            at = report[f"teleop_at_{commit}"] = _session(srcs[f"at_{commit}"], args)
            sessions[f"at_{commit}"] = at
        per_cycle = report["service_cpu_us_per_cycle"] = {}
        for name, r in sessions.items():
            if "error" in r:
                continue
            rate = r["wall_rate_hz"]
            cpu = r["service_cpu_core"]
            per_cycle[name] = cpu / rate * 1e6 if rate > 0 and cpu is not None else None
    if not args.no_service_baseline:
        with tempfile.TemporaryDirectory() as d:
            try:
                base = _service_baseline(Path(d), args.seconds)
            except Exception as exc:  # a run that failed is a figure of its own
                base = {"error": f"{type(exc).__name__}: {exc}"}
            report["baseline_service_without_teleop"] = base
    report["load_average_1_5_15"] = {"start": load0, "end": os.getloadavg()}
    report["cpus"] = os.cpu_count()
    print(json.dumps(_finite(report), indent=2, allow_nan=False))


if __name__ == "__main__":
    main()
