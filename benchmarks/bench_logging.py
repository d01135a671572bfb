"""Logging-layer costs: per-message MCAP write cost, bytes/s at 1 kHz, Rerun send cost.

Prints one JSON object. Baselines measured in the same run: a bare CDR encode (what the
recorder cannot avoid) for the write cost, the generic (rosbags) CDR encoder against the
hand-written one (``fast_encode=False`` / default), and one ``rr.log`` per sample for send_columns.

    .venv/bin/python benchmarks/bench_logging.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from continuum_wrench.logging import McapRecorder, QueuedSink, RecordingInfo, open_recording
from continuum_wrench.logging.cdr_generic import generic_encoder
from continuum_wrench.logging.topics import TOPICS, check_record

NAMES = [f"s{s}b{b}" for s in (1, 2, 3) for b in (1, 2, 3)]
PSI = ["theta1L", "delta1", "theta2L", "delta2", "theta3L", "delta3"]


def cycle(i: int, stamp: int, rnd: random.Random) -> dict[str, dict]:
    """One cycle of every topic with sensor-like noise (noise limits compression)."""
    g = rnd.gauss
    return {
        "/loadcell/raw": {
            "seq": i,
            "counts": [int(32768 + 500 * k + g(0, 30)) for k in range(9)],
            "status": [0] * 9,
        },
        "/backbone/state": {
            "name": NAMES,
            "position": [1e-3 * math.sin(i * 1e-3) * (k + 1) + g(0, 1e-7) for k in range(9)],
            "effort": [2.0 + 0.1 * k + g(0, 0.005) for k in range(9)],
        },
        "/robot/configuration": {"name": PSI, "psi_rad": [1.5 + g(0, 1e-4) for _ in PSI]},
        "/wrench/estimate": {
            "force_n": [g(0, 0.003), g(0, 0.003), 0.049 + g(0, 0.003)],
            "torque_nm": [g(0, 1e-4) for _ in range(3)],
        },
        "/wrench/estimate/quality": {
            "valid": True,
            "condition": 40 + g(0, 0.01),
            "force_bound_n": 0.012 + g(0, 1e-5),
            "moment_bound_nm": 3e-4 + g(0, 1e-7),
            "chi": 1.7 + g(0, 1e-4),
        },
        "/sim/truth/wrench": {"force_n": [0.0, 0.0, 0.049], "torque_nm": [0.0, 0.0, 0.0]},
        "/timing": {
            "arrival_ns": stamp,
            "published_ns": stamp + 40_000 + int(abs(g(0, 5000))),
            "seq": i,
        },
    }


def bench_mcap(seconds: float, tmp: Path) -> dict:
    rnd = random.Random(1)
    n = int(seconds * 1000)
    cycles = [cycle(i, 10**9 + i * 10**6, rnd) for i in range(n)]
    msgs = n * len(cycles[0])

    # baseline: topic-table encode only (validation + dict build), no CDR, no file
    t = time.perf_counter()
    for i, c in enumerate(cycles):
        for topic, rec in c.items():
            check_record(topic, 10**9 + i * 10**6, rec)
    encode_us = (time.perf_counter() - t) / msgs * 1e6

    # CDR encode alone (message dicts prebuilt): generic rosbags encoder vs hand-written
    msgs_built = [
        (TOPICS[topic].schema_name, check_record(topic, 10**9 + i * 10**6, r))
        for i, c in enumerate(cycles)
        for topic, r in c.items()
    ]
    generic = {s.schema_name: generic_encoder(s.schema_name, s.msgdef) for s in TOPICS.values()}
    fast = {s.schema_name: s.cdr_encode for s in TOPICS.values() if s.cdr_encode is not None}
    cdr_us = {}
    for label, table in (("generic", generic), ("fast", fast)):
        t = time.perf_counter()
        for name, m in msgs_built:
            table[name](m)
        cdr_us[label] = (time.perf_counter() - t) / msgs * 1e6

    # the service publishes each topic's typed record (logging.topics), not a dict
    typed_cycles = [{t: TOPICS[t].coerce(r) for t, r in c.items()} for c in cycles]
    write_us = {}
    for label, fast_encode, recs in (
        ("generic", False, cycles),
        ("fast", True, cycles),
        ("typed", True, typed_cycles),
    ):
        path = tmp / f"bench_{label}.mcap"
        rec = McapRecorder(
            path, RecordingInfo(robot_config_toml="[robot]\n" * 20), fast_encode=fast_encode
        )
        t = time.perf_counter()
        for i, c in enumerate(recs):
            stamp = 10**9 + i * 10**6
            for topic, r in c.items():
                rec.publish(topic, stamp, r)
        rec.close()
        write_us[label] = (time.perf_counter() - t) / msgs * 1e6
    size = (tmp / "bench_fast.mcap").stat().st_size

    # queued: cost seen by the caller (put_nowait) with the recorder in its own thread
    path2 = tmp / "bench_q.mcap"
    q = QueuedSink(McapRecorder(path2), maxsize=msgs + 1)
    t = time.perf_counter()
    for i, c in enumerate(cycles):
        stamp = 10**9 + i * 10**6
        for topic, r in c.items():
            q.publish(topic, stamp, r)
    caller_us = (time.perf_counter() - t) / msgs * 1e6
    q.close(timeout=120)

    path = tmp / "bench_fast.mcap"
    with open_recording(path) as r:
        t = time.perf_counter()
        count = sum(1 for _ in r.iter())
        read_us = (time.perf_counter() - t) / count * 1e6
        t = time.perf_counter()
        raw = sum(
            1 for _ in r.iter(topics=["/loadcell/raw", "/backbone/state", "/robot/configuration"])
        )
        replay_s = time.perf_counter() - t
    return {
        "topics_per_cycle": len(cycles[0]),
        "messages": msgs,
        "baseline_table_encode_us_per_msg": round(encode_us, 2),
        "cdr_encode_generic_us_per_msg": round(cdr_us["generic"], 2),
        "cdr_encode_fast_us_per_msg": round(cdr_us["fast"], 2),
        "mcap_write_generic_us_per_msg": round(write_us["generic"], 2),
        "mcap_write_us_per_msg": round(write_us["fast"], 2),
        "mcap_write_us_per_cycle": round(write_us["fast"] * len(cycles[0]), 1),
        "mcap_write_typed_records_us_per_msg": round(write_us["typed"], 2),
        "mcap_write_typed_records_us_per_cycle": round(write_us["typed"] * len(cycles[0]), 1),
        "mcap_write_generic_us_per_cycle": round(write_us["generic"] * len(cycles[0]), 1),
        "queued_publish_caller_us_per_msg": round(caller_us, 2),
        "queued_drops": q.stats()["dropped"],
        "bytes_per_s_at_1khz_all_topics": round(size / seconds),
        "bytes_per_cycle": round(size / n, 1),
        "read_decode_us_per_msg": round(read_us, 2),
        "replay_topics_read_x_realtime": round(seconds / replay_s, 1) if raw else None,
    }


def bench_rerun(tmp: Path) -> dict:
    try:
        import rerun as rr
    except ImportError:
        return {"skipped": "rerun-sdk not installed"}
    from continuum_wrench.logging.rerun_sink import RerunSink

    rec = rr.RecordingStream("bench", make_default=False)
    rec.save(tmp / "b.rrd")
    t = time.perf_counter()
    rec.log("/warm", rr.Scalars([0.0]))
    first_log_s = time.perf_counter() - t
    n = 1000
    values = np.random.default_rng(0).normal(size=(n, 3))
    times = np.arange(n) * 1e-3
    t = time.perf_counter()
    for i in range(n):
        rec.set_time("time", duration=times[i])
        rec.log("/per_sample", rr.Scalars(values[i]))
    per_call_us = (time.perf_counter() - t) / n * 1e6
    t = time.perf_counter()
    rec.send_columns(
        "/columns",
        indexes=[rr.TimeColumn("time", duration=times)],
        columns=rr.Scalars.columns(scalars=values),
    )
    send_columns_ms = (time.perf_counter() - t) * 1e3
    rec.flush()
    rec.disconnect()

    t = time.perf_counter()
    sink = RerunSink("save", tmp / "view.rrd")
    init_s = time.perf_counter() - t
    rnd = random.Random(2)
    cycles = [cycle(i, 10**9 + i * 10**6, rnd) for i in range(5000)]
    t = time.perf_counter()
    for i, c in enumerate(cycles):
        stamp = 10**9 + i * 10**6
        for topic, r in c.items():
            sink.publish(topic, stamp, r)
    sink_us_per_cycle = (time.perf_counter() - t) / len(cycles) * 1e6
    sink.close()
    return {
        "first_log_s": round(first_log_s, 4),
        "baseline_log_per_sample_us": round(per_call_us, 1),
        "send_columns_1000_rows_ms": round(send_columns_ms, 3),
        "rerun_sink_init_s": round(init_s, 3),
        "rerun_sink_us_per_1khz_cycle": round(sink_us_per_cycle, 1),
        "rerun_sink_rows_sent_for_5s": sink.rows_sent,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds at 1 kHz")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        out = {
            "python": sys.version.split()[0],
            "topics": sorted(TOPICS),
            "mcap": bench_mcap(args.seconds, tmp),
            "rerun": bench_rerun(tmp),
        }
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
