"""The acquisition service's user-space instructions per sample, counted by callgrind.

Wall-clock and CPU-time figures of the service swing by a factor of two or more on a shared
2-core VM (steal time, other tenants); an instruction count does not. This benchmark runs
the service on ``sim://?clock=virtual`` (the board in lockstep: the same samples whatever
the speed) under ``valgrind --tool=callgrind`` with instrumentation off, switches it on at
sample ``--warm`` and off ``--samples`` later (``callgrind_control``, from outside: the
harness waits at those samples until told to go on), and divides. The board's process is
not counted (valgrind does not follow it). Every thread of the service's process is.

Modes, each one run: ``bare`` (no sink), ``view`` (``--save-view`` only), ``record``
(``--record`` only), ``full`` (both, at rest) and ``move`` (both, a move to a bent pose
during the counted samples: the paper's terms are recomputed at every new set of actuator
positions). The baseline in the same run is ``bare``: the shares of the sinks are the
differences. Prints one JSON object. Needs valgrind (the figures of docs/performance.md).

    .venv/bin/python benchmarks/bench_service_instructions.py [--samples 1000] [--modes ...]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HARNESS = r"""
import asyncio, os, sys, tempfile, time
flag, n, warm, mode = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
from continuum_wrench.daq import service as svc
from continuum_wrench.daq.runner import RunOptions, run_service
orig = svc.AcquisitionService._cycle
count = [0]
def wait_for(path):
    while not os.path.exists(path):
        time.sleep(0.05)
async def cycle(self, sample):
    count[0] += 1
    if count[0] == warm:
        open(flag + ".ready", "w").close(); wait_for(flag + ".go")
    await orig(self, sample)
    if count[0] == warm + n:
        open(flag + ".done", "w").close(); wait_for(flag + ".end")
svc.AcquisitionService._cycle = cycle
d = tempfile.mkdtemp()
kw = dict(backend_url="sim://?clock=virtual", duration_s=(warm + n + 300) / 1000)
if mode in ("record", "full", "move"):
    kw["record_path"] = os.path.join(d, "r.mcap")
if mode in ("view", "full", "move"):
    kw["save_view_path"] = os.path.join(d, "v.rrd")
if mode == "move":
    kw.update(psi_deg=[70, -45, 60, 0, 50, 150], move_duration_s=3.0)
st = asyncio.run(run_service(RunOptions(**kw, signals=False, status=False, loop_cpu=None)))
print("samples", st.get("samples"), "faults", st.get("faults"))
"""

MODES = ("bare", "view", "record", "full", "move")


def count(mode: str, samples: int, warm: int, work: Path) -> int:
    """Instructions of ``samples`` samples of the service in ``mode`` (callgrind)."""
    script = work / "harness.py"
    script.write_text(HARNESS)
    flag = work / f"flag_{mode}"
    out = work / f"cg_{mode}.out"
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    log = work / f"{mode}.log"
    with open(log, "w") as err:
        return _counted(mode, samples, warm, script, flag, out, env, err, log)


def _counted(
    mode: str,
    samples: int,
    warm: int,
    script: Path,
    flag: Path,
    out: Path,
    env: dict[str, str],
    err: object,
    log: Path,
) -> int:
    proc = subprocess.Popen(
        [
            "valgrind",
            "--tool=callgrind",
            "--instr-atstart=no",
            f"--callgrind-out-file={out}",
            sys.executable,
            str(script),
            str(flag),
            str(samples),
            str(warm),
            mode,
        ],
        stdout=subprocess.DEVNULL,
        stderr=err,  # type: ignore[arg-type]
        env=env,
    )

    def wait_file(suffix: str) -> None:
        while not Path(f"{flag}{suffix}").exists():
            if proc.poll() is not None:
                raise RuntimeError(f"{mode}: the service ended before sample {warm + samples}")
            time.sleep(0.2)

    def control(state: str) -> None:
        subprocess.run(
            ["callgrind_control", "-i", state, str(proc.pid)],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    wait_file(".ready")
    control("on")
    Path(f"{flag}.go").touch()
    wait_file(".done")
    control("off")
    Path(f"{flag}.end").touch()
    if proc.wait(timeout=600) != 0:
        tail = [x for x in log.read_text().splitlines() if "==" not in x][-4:]
        raise RuntimeError(f"{mode}: the service exited {proc.returncode}: {tail}")
    m = re.search(r"^totals:\s+(\d+)", out.read_text(), re.MULTILINE)
    if m is None:
        raise RuntimeError(f"{mode}: no totals in {out}")
    return int(m.group(1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000, help="samples counted per mode")
    ap.add_argument("--warm", type=int, default=800, help="samples before counting starts")
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    args = ap.parse_args()
    missing = [t for t in ("valgrind", "callgrind_control") if shutil.which(t) is None]
    if missing:
        print(json.dumps({"error": f"needs {', '.join(missing)} (apt install valgrind)"}))
        return 2
    per: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in args.modes:
            per[mode] = round(count(mode, args.samples, args.warm, Path(tmp)) / args.samples)
    out: dict[str, object] = {
        "samples": args.samples,
        "instructions_per_sample": per,
        "baseline": "bare",
    }
    bare = per.get("bare")
    if bare:
        out["relative_to_bare"] = {m: round(v / bare, 3) for m, v in per.items()}
        if "record" in per:
            out["recorder_instructions_per_sample"] = per["record"] - bare
        if "view" in per:
            out["view_instructions_per_sample"] = per["view"] - bare
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
