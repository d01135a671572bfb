"""The acquisition service at 1 kHz on ``sim://`` with recording and ``--save-view`` on.

Measures sample gaps, sample-to-estimate latency (p50/p99/max; ``wire_latency_us`` from the
bus's receive time of the sample's last frame, so with the wait before the loop read it),
the service process's CPU
fraction, the simulated board's CPU (its own process), sink drops, then replays the
recording with ``--speed max`` (x real time, bit-exactness), without and with ``--out``.
Baselines measured in the same run: the backend alone (samples read and dropped, no
estimate, no sinks), the floor of the service's CPU on this link; a numpy 6x6 solve and a
fixed pure-Python workload (how fast the machine was just then).

``steady`` covers the run from 1 s after the loop started until 0.5 s before its end (no
set-up, no close): the service's CPU per sample, split by thread (``/proc/self/task``),
and the children's (the simulated board; the view, the child at nice > 0), and the
latencies of the samples from then to the end (those queued while the run was set up
waited for the loop to start: they are in the whole run's ``latency_us`` and
``wire_latency_us``). ``--seconds 600 --no-replay`` is the 10-minute measurement.

    .venv/bin/python benchmarks/bench_service.py [--seconds 60] [--backend sim://] [--cpu auto]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.daq.replay import ReplayOptions, replay
from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.host.cpu import parse_cpu


async def _backend_only(url: str, seconds: float, switch_interval_s: float) -> dict:
    old = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval_s)
    try:
        b = open_backend(url)
        await b.open()
        cpu0, t0, n = time.process_time(), time.monotonic(), 0
        while time.monotonic() - t0 < seconds:
            await b.read_sample()
            n += 1
        wall = time.monotonic() - t0
        cpu = time.process_time() - cpu0
        await asyncio.wait_for(b.close(), 10)
    finally:
        sys.setswitchinterval(old)
    return {"samples": n, "cpu_fraction": cpu / wall}


def _descendant_cpu_s() -> float:
    """CPU seconds used so far by the simulated boards (children of the fork server)."""
    from continuum_wrench.host.children import server_pid

    server = server_pid()
    if server is None:
        return 0.0
    total, tck = 0.0, os.sysconf("SC_CLK_TCK")
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == server:  # ppid
            total += (int(fields[11]) + int(fields[12])) / tck
    return total


def _board_cpu_during(seconds: float) -> dict[str, float]:
    """Sample the boards' CPU from 1 s into the run until 0.5 s before its end."""
    out: dict[str, float] = {}

    def sample() -> None:
        time.sleep(1.0)
        c0, t0 = _descendant_cpu_s(), time.monotonic()
        time.sleep(max(0.5, seconds - 1.5))
        out["board_cpu_fraction"] = (_descendant_cpu_s() - c0) / (time.monotonic() - t0)

    threading.Thread(target=sample, daemon=True).start()
    return out


_TCK = os.sysconf("SC_CLK_TCK")


def _stat_fields(path: str) -> list[str] | None:
    try:
        with open(path) as f:
            return f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds of each live thread of this process, by Python thread name (the OS name
    for threads Python did not start)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        fields = _stat_fields(f"/proc/self/task/{tid}/stat")
        if fields is None:
            continue
        name = names.get(int(tid))
        if name is None:
            with contextlib.suppress(OSError), open(f"/proc/self/task/{tid}/comm") as f:
                name = f"os:{f.read().strip()}"
        key = name or f"tid{tid}"
        out[key] = out.get(key, 0.0) + (int(fields[11]) + int(fields[12])) / _TCK
    return out


def _children_cpu_s() -> dict[str, float]:
    """CPU seconds of the fork server's children: ``view`` (nice > 0), ``board`` (the rest)."""
    from continuum_wrench.host.children import server_pid

    server = server_pid()
    out = {"board": 0.0, "view": 0.0}
    if server is None:
        return out
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        fields = _stat_fields(f"/proc/{entry}/stat")
        if fields is None or int(fields[1]) != server:  # ppid
            continue
        kind = "view" if int(fields[16]) > 0 else "board"  # field 19: nice
        out[kind] += (int(fields[11]) + int(fields[12])) / _TCK
    return out


class _Steady:
    """CPU per sample while the loop runs: from 1 s after it starts to 0.5 s before the end."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.result: dict[str, object] = {}
        self._thread: threading.Thread | None = None

    def latency_after_start(self) -> dict[str, object]:
        """The latencies of the samples from 1 s after the loop started to the end (the
        samples queued while the run was set up waited for the loop to start)."""
        service = getattr(self, "service", None)
        if service is None:
            return {}
        st, (a, b) = service.stats, self.marks  # type: ignore[attr-defined]

        def pct(values: object) -> dict[str, float] | None:
            v = np.frombuffer(values, dtype=np.int64) / 1e3  # type: ignore[arg-type]
            if not v.size:
                return None
            return {
                "p50": float(np.percentile(v, 50)),
                "p99": float(np.percentile(v, 99)),
                "max": float(v.max()),
                "n": int(v.size),
            }

        return {
            "latency_us": pct(st.latencies_ns[a:]),
            "wire_latency_us": pct(st.wire_latencies_ns[b:]),
        }

    def on_start(self, service: object) -> None:
        self._thread = threading.Thread(target=self._watch, args=(service,), daemon=True)
        self._thread.start()

    def _snap(self, service: object) -> tuple[float, int, float, dict, dict]:
        return (
            time.monotonic(),
            service.stats.samples,  # type: ignore[attr-defined]
            time.process_time(),
            _thread_cpu_s(),
            _children_cpu_s(),
        )

    def _watch(self, service: object) -> None:
        time.sleep(1.0)
        self.service = service
        st = service.stats  # type: ignore[attr-defined]
        self.marks = (len(st.latencies_ns), len(st.wire_latencies_ns))
        t0, n0, p0, th0, ch0 = self._snap(service)
        time.sleep(max(0.5, self.seconds - 1.5))
        t1, n1, p1, th1, ch1 = self._snap(service)
        n, wall = max(n1 - n0, 1), t1 - t0
        us = 1e6 / n
        self.result = {
            "wall_s": round(wall, 3),
            "samples": n1 - n0,
            "rate_hz": round((n1 - n0) / wall, 1),
            "process_cpu_fraction": round((p1 - p0) / wall, 4),
            "process_cpu_us_per_sample": round((p1 - p0) * us, 1),
            "thread_cpu_us_per_sample": {
                k: round((v - th0.get(k, 0.0)) * us, 1)
                for k, v in sorted(th1.items(), key=lambda kv: -kv[1] + th0.get(kv[0], 0.0))
                if v - th0.get(k, 0.0) > 0
            },
            "children_cpu_fraction": {k: round((ch1[k] - ch0[k]) / wall, 4) for k in ch1},
            "children_cpu_us_per_sample": {k: round((ch1[k] - ch0[k]) * us, 1) for k in ch1},
        }


def _solve_us() -> float:
    """Median time of one 6x6 numpy.linalg.solve (the estimation benchmarks' baseline)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((6, 6)) + 6 * np.eye(6)
    b = rng.standard_normal(6)
    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(2000):
            np.linalg.solve(a, b)
        times.append((time.perf_counter() - t0) / 2000 * 1e6)
    return sorted(times)[len(times) // 2]


def _machine_ms() -> float:
    """Median time of a fixed pure-Python workload: how fast this machine was just now.

    Measured before and after the run, it tells a slow run on a slowed-down (shared) VM
    from a slow run of the code."""

    def work() -> int:
        acc = 0
        for i in range(50_000):
            acc = (acc + i * i) % 1_000_003
        return acc

    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        work()
        times.append((time.perf_counter() - t0) * 1e3)
    return sorted(times)[len(times) // 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--backend", default="sim://")
    ap.add_argument("--switch-interval", type=float, default=5e-3)
    ap.add_argument("--baseline-seconds", type=float, default=5.0)
    ap.add_argument("--cpu", default="auto", help="the run's loop CPU: auto, none or N")
    ap.add_argument("--no-replay", action="store_true", help="skip the replay of the recording")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        rec, view = Path(d) / "bench.mcap", Path(d) / "bench.rrd"
        machine_before = _machine_ms()
        solve_us = _solve_us()
        load_before = os.getloadavg()
        steady = _Steady(args.seconds)
        base = asyncio.run(_backend_only(args.backend, args.baseline_seconds, args.switch_interval))
        board = _board_cpu_during(args.seconds)
        s = asyncio.run(
            run_service(
                RunOptions(
                    backend_url=args.backend,
                    record_path=rec,
                    save_view_path=view,
                    duration_s=args.seconds,
                    status=False,
                    signals=False,
                    switch_interval_s=args.switch_interval,
                    loop_cpu=parse_cpu(args.cpu),
                    on_start=steady.on_start,
                )
            )
        )
        machine_after = _machine_ms()
        load_after = os.getloadavg()
        keys = ("samples", "bit_exact", "compared", "elapsed_s", "x_real_time")
        r0 = r = dict.fromkeys(keys)
        if not args.no_replay:
            r0 = replay(ReplayOptions(rec, progress=False))
            r = replay(ReplayOptions(rec, out_path=Path(d) / "re.mcap", progress=False))
        out = {
            "backend": args.backend,
            "seconds": args.seconds,
            "switch_interval_s": args.switch_interval,
            "loop_cpu": s["loop_cpu"],
            "samples": s["samples"],
            "rate_hz": s["rate_hz"],
            "gaps": s["gaps"],
            "lost_samples": s["lost_samples"],
            "faults": s["faults"],
            "hold_reasons": s["hold_reasons"],
            "latency_us": s["latency_us"],
            "wire_latency_us": s.get("wire_latency_us"),
            "cpu_fraction": s["cpu_fraction"],
            "sink_drops": s["sink_drops"],
            "sinks": {
                x["name"]: {k: x[k] for k in ("published", "written", "dropped")}
                for x in s["sinks"]
            },
            "backend_close": s["backend_close"],
            "mcap_bytes": rec.stat().st_size,
            "rrd_bytes": view.stat().st_size,
            "board_cpu_fraction": board.get("board_cpu_fraction"),
            "steady": {**steady.result, **steady.latency_after_start()},
            "baseline_backend_only": base,
            "baseline_solve6_us": round(solve_us, 3),
            "machine_ms_before_after": [round(machine_before, 2), round(machine_after, 2)],
            "loadavg_before_after": [round(load_before[0], 2), round(load_after[0], 2)],
            "replay": {k: r0[k] for k in keys},
            "replay_with_out": {k: r[k] for k in keys},
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
