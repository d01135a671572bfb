"""Replay input speed: the public-API reader against the hand-written one it replaced.

Prints one JSON object. Writes a ``--seconds`` recording at 1 kHz (every per-sample topic,
through ``McapRecorder``), then reads the replay topics back (``open_recording`` +
``iter(topics=REPLAY_TOPICS)``, the replay's input) with:

- ``public``: ``continuum_wrench.logging.reader`` (mcap's public ``StreamReader`` and
  ``breakup_chunk``, the hand-written CDR decoders);
- ``hand_written`` (the baseline, same run): the reader before issue 17, with its own MCAP
  file parser, loaded from git history (``--baseline-commit``); skipped without git.

Both must yield the same records. Interleaved ``--repeats`` times; minimum and median.

    .venv/bin/python benchmarks/bench_replay_read.py [--seconds 60] [--repeats 3]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from continuum_wrench.logging import REPLAY_TOPICS, McapRecorder, RecordingInfo, open_recording

ROOT = Path(__file__).resolve().parents[1]
BASELINE_COMMIT = "79dc3a6"  # the last commit with the hand-written MCAP file reader
NAMES = [f"s{s}b{b}" for s in (1, 2, 3) for b in (1, 2, 3)]
PSI = ["theta1L", "delta1", "theta2L", "delta2", "theta3L", "delta3"]


def _write(path: Path, seconds: float) -> int:
    n = int(seconds * 1000)
    with McapRecorder(path, RecordingInfo(robot_config_toml="[robot]\n")) as rec:
        for i in range(n):
            st = 1_700_000_000 * 10**9 + i * 10**6
            s = math.sin(i * 1e-3)
            rec.publish(
                "/loadcell/raw",
                st,
                {
                    "seq": i,
                    "counts": [(32768 + 37 * k + i % 200) for k in range(9)],
                    "status": [0] * 9,
                },
            )
            rec.publish(
                "/backbone/state",
                st,
                {
                    "name": NAMES,
                    "position": [1e-3 * s * (k + 1) for k in range(9)],
                    "effort": [2.0 + 0.1 * k + 0.01 * math.cos(i + k) for k in range(9)],
                },
            )
            rec.publish("/robot/configuration", st, {"name": PSI, "psi_rad": [1.5 + s] * 6})
            rec.publish("/wrench/estimate", st, {"force_n": [s, 0, 0.05], "torque_nm": [0, 0, 0]})
            rec.publish(
                "/wrench/estimate/quality",
                st,
                {
                    "valid": True,
                    "condition": 40.0,
                    "force_bound_n": 0.01,
                    "moment_bound_nm": 3e-4,
                    "chi": 1.7,
                },
            )
            rec.publish("/timing", st, {"arrival_ns": st, "published_ns": st + 40_000, "seq": i})
    return n


def _baseline_reader(commit: str) -> Any | None:
    """The old reader module from git history, or None."""
    try:
        src = subprocess.run(
            ["git", "show", f"{commit}:src/continuum_wrench/logging/reader.py"],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp()) / "old_reader.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("old_reader", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["old_reader"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _replay(opener: Any, path: Path) -> tuple[float, list[Any]]:
    t = time.perf_counter()
    with opener(path, require=REPLAY_TOPICS) as rec:
        got = list(rec.iter(topics=REPLAY_TOPICS))
    return time.perf_counter() - t, got


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--baseline-commit", default=BASELINE_COMMIT)
    args = p.parse_args(argv)
    old = _baseline_reader(args.baseline_commit)
    openers: dict[str, Any] = {"public": open_recording}
    if old is not None:
        openers["hand_written"] = old.open_recording
    times: dict[str, list[float]] = {k: [] for k in openers}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "replay.mcap"
        t = time.perf_counter()
        _write(path, args.seconds)
        write_s = time.perf_counter() - t
        records: dict[str, list[Any]] = {}
        for _ in range(args.repeats):
            for k, opener in openers.items():
                dt, records[k] = _replay(opener, path)
                times[k].append(dt)
        size = path.stat().st_size
    same = all(r == records["public"] for r in records.values())
    out = {
        "recording_s": args.seconds,
        "file_bytes": size,
        "write_s": round(write_s, 2),
        "replay_messages": len(records["public"]),
        "read_s_min": {k: round(min(v), 3) for k, v in times.items()},
        "read_s_median": {k: round(statistics.median(v), 3) for k, v in times.items()},
        "x_realtime_min": {k: round(args.seconds / min(v), 1) for k, v in times.items()},
        "same_records": same,
        "baseline": args.baseline_commit if old is not None else "skipped (no git)",
    }
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
