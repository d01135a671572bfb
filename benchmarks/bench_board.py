"""The simulated board's own CPU at 1 kHz real time (``sim://``, the board in its own process).

Measures, in one run:

- ``idle_timer``, the floor: a child process that only keeps a 1 kHz tick the way the board
  does (absolute deadlines, ``time.sleep`` to shortly before each, then a 50 us spin) and
  does nothing in it;
- ``board``: the board's process CPU (utime + stime from ``/proc/PID/stat``, every thread)
  over ``--seconds`` of real time while a host reads every sample, ``rest`` (motion
  disabled) and ``moving`` (motion enabled, the host streams setpoints of a slow continuous
  move between the straight pose and a bent one, so the plant re-solves its statics at its
  update rate the whole time), with the samples read, gaps and the board's late ticks
  (the board's host watchdog at 2 s: a host stalled past the default 50 ms on a busy
  machine would end the move; a fault that still comes ends the run, named in ``faults``);
- with ``--ref`` (default ``dc4e1f4``, the tree before this benchmark): the same two runs
  with the board of that git commit (its ``src`` tree, extracted with ``git archive``, run
  in a subprocess), interleaved with the current ones so that both see the same load;
- ``digest``: SHA-256 of a scripted 6000-tick run of the board (heartbeats, enable, a
  streamed move, disable, a stuck channel, a 25 g weight): every CAN frame it sends and
  the truth a host reads after every tick, for the current tree and the ref: whether the
  board's output is bit-identical; ``scripted_cpu_us_per_tick``: the CPU per tick of that
  run's work (model, plant, frames, truth copy, without the socket and the pacing), moving
  and at rest, the least of three runs per tree taken in turn: the work itself, apart
  from how much of a core a busy machine leaves the real-time board.

Prints one JSON object: ``core`` is CPU seconds per wall second, ``cpu_us_per_tick`` CPU
per sample the host read (per tick the board ran: on a machine too busy for it the board
gives up ticks, ``overruns``, and its core fraction drops with them).

    .venv/bin/python benchmarks/bench_board.py [--seconds 20] [--ref dc4e1f4 | --ref none]
        [--url sim://?scenario=PATH]
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import math
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent
#: a bent configuration of the default bench plan (C1), degrees: the far end of the move
PSI_DEG = (60.0, -45.0, 30.0, 0.0, 10.0, 150.0)
MOVE_PERIOD_S = 6.0
SPIN_NS = 50_000  # the board in its own process spins this long before each deadline
DIGEST_TICKS = 6000
#: the board's host watchdog in the CPU runs (s): the default 0.05 trips on a busy machine
WATCHDOG_S = 2.0


def _cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads), seconds."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------- workers
def idle_timer(seconds: float) -> dict[str, float]:
    """A 1 kHz tick that does nothing, paced as the board paces itself."""
    period = 1_000_000
    start = time.monotonic_ns()
    c0, k = _cpu_s(os.getpid()), 0
    end = start + int(seconds * 1e9)
    while True:
        k += 1
        deadline = start + k * period
        if deadline > end:
            break
        sleep_ns = deadline - time.monotonic_ns() - SPIN_NS
        if sleep_ns > 0:
            time.sleep(sleep_ns / 1e9)
        while time.monotonic_ns() < deadline:
            pass
    return {"core": round((_cpu_s(os.getpid()) - c0) / seconds, 4), "ticks": k - 1}


async def board_cpu(seconds: float, moving: bool, url: str = "sim://") -> dict[str, object]:
    """Host reads every sample of ``url`` for ``seconds``; the board process's CPU."""
    from continuum_wrench.actuation.registry import open_backend
    from continuum_wrench.errors import DeviceFaultError
    from continuum_wrench.estimation import RobotModel

    qa = RobotModel.reference().joint_values(np.radians(PSI_DEG))
    async with open_backend(url) as b:
        board = b.board  # type: ignore[attr-defined]
        for _ in range(300):  # past the board's start-up
            await b.read_sample()
        if moving:
            await b.enable()
        before = board.call("stats")
        gaps0 = b.stats.gaps
        faults: list[str] = []
        t0 = time.monotonic()
        c0, n = _cpu_s(board.pid), 0
        t0_ns = time.monotonic_ns()
        while time.monotonic() - t0 < seconds:
            await b.read_sample(timeout_s=1.0)
            n += 1
            now = time.monotonic_ns()  # the backend's clock: the setpoint's time
            if moving and b.setpoint_due(now):
                w = (1.0 - math.cos(2.0 * math.pi * (now - t0_ns) / 1e9 / MOVE_PERIOD_S)) / 2.0
                try:
                    await b.write_setpoints(w * qa, t_ns=now)
                except DeviceFaultError:
                    # the measurement ends here (its span is the wall time until now)
                    faults.append(b.device.fault.name)
                    break
        wall = time.monotonic() - t0
        cpu = _cpu_s(board.pid) - c0
        after = board.call("stats")
        gaps = b.stats.gaps - gaps0
        if moving and not faults:
            await b.disable()
    return {
        "core": round(cpu / wall, 4),
        # per tick the board ran (a board starved on a busy machine skips ticks: overruns)
        "cpu_us_per_tick": round(cpu / max(n, 1) * 1e6, 1),
        "samples": n,
        "rate_hz": round(n / wall, 1),
        "gaps": gaps,
        "late_ticks": after["late_ticks"] - before["late_ticks"],
        "overruns": after["overruns"] - before["overruns"],
        "faults": faults,
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def digest_run(ticks: int = DIGEST_TICKS) -> dict[str, object]:
    """SHA-256 of a scripted run: every frame the board sends, the truth after every tick;
    and the CPU per tick of that work (model, plant, frames, truth copy; no socket, no
    pacing) while moving (ticks 100-4000) and at rest after the move (4600-6000)."""
    from continuum_wrench.actuation.can_codec import CanCodec
    from continuum_wrench.actuation.messages import (
        ActuatorSetpoints,
        Command,
        DeviceCommand,
        HostHeartbeat,
    )
    from continuum_wrench.estimation import RobotModel

    try:  # the public names (since the public-names change); the ref tree has the old ones
        from continuum_wrench.sim_backend.devices.board_process import (
            TruthWriter as _TruthWriter,
        )
        from continuum_wrench.sim_backend.devices.board_process import (
            truth_layout as _layout,
        )
        from continuum_wrench.sim_backend.devices.board_process import (
            truth_size as _truth_size,
        )
        from continuum_wrench.sim_backend.devices.board_process import (
            truth_slot_size as _slot_size,
        )
    except ImportError:
        from continuum_wrench.sim_backend.devices.board_process import (  # type: ignore[attr-defined,no-redef]
            _layout,
            _slot_size,
            _truth_size,
            _TruthWriter,
        )
    from continuum_wrench.sim_backend.scenario import build_model

    n = 3
    scenario = {"load": [{"kind": "weight", "mass_g": 25.0, "start_s": 1.0, "ramp_s": 0.5}]}
    model = build_model(n, scenario=scenario)
    codec = CanCodec(n)
    buf = np.zeros(_truth_size(n))
    write = _TruthWriter(buf, model.plant, n)
    slot, layout = _slot_size(n), _layout(n)
    qa = RobotModel.reference().joint_values(np.radians(PSI_DEG))
    encoder = model.config.encoder
    h = hashlib.sha256()
    cpu = {"moving": 0.0, "rest": 0.0}
    for k in range(ticks):
        t = k * 1_000_000
        c0 = time.thread_time()
        out = []
        if k % 10 == 0:
            out += model.handle(HostHeartbeat(k // 10 % 256), t)
        if k == 50:
            out += model.handle(DeviceCommand(Command.ENABLE), t)
        if 50 < k <= 4000 and k % 4 == 0:
            w = (1.0 - math.cos(2.0 * math.pi * (k - 50) / 6000.0)) / 2.0
            out += model.handle(ActuatorSetpoints(encoder.to_counts(w * qa)), t)
        if k == 4500:
            out += model.handle(DeviceCommand(Command.DISABLE), t)
        if k == 5000:
            model.inject("stuck", 2)
        out += model.tick(t)
        frames = [f for m in out for f in codec.encode(m)]
        write(t)
        c1 = time.thread_time()
        if 100 <= k < 4000:
            cpu["moving"] += c1 - c0
        elif k >= 4600:
            cpu["rest"] += c1 - c0
        for f in frames:
            h.update(f.arbitration_id.to_bytes(2, "little") + f.data)
        # what a host reads: the newest whole slot, without its lock and generation
        a, b = buf[:slot], buf[slot:]
        newest = a if a[1] >= b[1] else b
        for _key, _shape, lo, hi in layout:
            h.update(newest[lo:hi].tobytes())
    return {
        "digest": h.hexdigest(),
        "cpu_us_per_tick": {
            "moving": round(cpu["moving"] / 3900 * 1e6, 1),
            "rest": round(cpu["rest"] / (ticks - 4600) * 1e6, 1),
        },
    }


# ---------------------------------------------------------------------- driver
def _worker(args: argparse.Namespace) -> dict[str, object]:
    if args.worker == "idle":
        return idle_timer(args.seconds)
    if args.worker == "digest":
        return digest_run()
    url = args.url
    if url == "sim://":
        # a busy machine stalls the host now and then past the board's 50 ms watchdog,
        # which ends a move: this board waits longer (both trees read the same key)
        with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as f:
            f.write(f"[device]\nhost_heartbeat_timeout_s = {WATCHDOG_S}\n")
        url = f"sim://?scenario={f.name}"
    try:
        return asyncio.run(board_cpu(args.seconds, args.worker == "moving", url))
    finally:
        if url != args.url:
            os.unlink(url.partition("=")[2])


def _run(kind: str, seconds: float, src: Path, url: str = "sim://") -> dict[str, object]:
    """One worker in a subprocess on the tree ``src`` (its ``continuum_wrench``)."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, str(HERE), "--worker", kind, "--seconds", str(seconds), "--url", url]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1:] or ["failed"]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _extract(ref: str, into: Path) -> Path:
    """The ``src`` tree of git commit ``ref`` under ``into``."""
    blob = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", ref, "src"],
        capture_output=True,
        check=True,
    ).stdout
    with tarfile.open(fileobj=BytesIO(blob)) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--ref", default="dc4e1f4", help="git commit of the baseline board, or none")
    ap.add_argument("--url", default="sim://", help="the simulated board (a sim:// URL)")
    ap.add_argument(
        "--worker", choices=("idle", "rest", "moving", "digest"), help=argparse.SUPPRESS
    )
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(_worker(a)))
        return 0
    cur = ROOT / "src"
    out: dict[str, object] = {
        "seconds": a.seconds,
        "url": a.url,
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
    with tempfile.TemporaryDirectory() as d:
        ref = None if a.ref == "none" else _extract(a.ref, Path(d))
        out["idle_timer"] = _run("idle", a.seconds, cur)
        board: dict[str, object] = {}
        base: dict[str, object] = {}
        for kind in ("rest", "moving"):
            board[kind] = _run(kind, a.seconds, cur, a.url)
            if ref is not None:
                base[kind] = _run(kind, a.seconds, ref, a.url)
        out["board"] = board
        # the scripted run three times per tree, in turn: its digest, and the least CPU
        # per tick of the three (the least disturbed by the rest of the machine)
        trees = {"current": cur, **({"ref": ref} if ref is not None else {})}
        runs: dict[str, list[dict[str, object]]] = {name: [] for name in trees}
        for _ in range(3):
            for name, src in trees.items():
                runs[name].append(_run("digest", 0, src))
        digest: dict[str, object] = {}
        scripted: dict[str, object] = {}
        for name, done in runs.items():
            digest[name] = done[0].get("digest")
            costs = [d["cpu_us_per_tick"] for d in done if "cpu_us_per_tick" in d]
            scripted[name] = (
                {phase: min(c[phase] for c in costs) for phase in ("moving", "rest")}
                if costs
                else done[0]
            )
        if ref is not None:
            out["ref"] = {"commit": a.ref, "board": base}
            digest["bit_identical"] = digest["ref"] == digest["current"]
        out["digest"] = digest
        out["scripted_cpu_us_per_tick"] = scripted
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
