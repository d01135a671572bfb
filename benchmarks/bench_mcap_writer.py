"""MCAP writer cost per message: foxglove-sdk's writer against mcap's public Writer.

Prints one JSON object. All measured in the same run, on the same typed records (a 1 kHz
cycle of the seven per-sample topics with sensor-like noise), packed to CDR once by the
topics' hand-written ``cdr_pack`` (``cdr_pack_only``, what every writer below is handed:
the writers' figures are the writing alone):

- ``private_fast_path`` (the old baseline): mcap's Writer with the Message records packed
  straight into its open chunk through its name-mangled private state (what
  ``logging/fast_messages.py`` did before issue 17; re-created here, benchmarks only).
- ``mcap_public``: ``mcap.writer.Writer.add_message`` (log time = the stamp, publish time =
  the write time), the recorder's writer.
- ``foxglove``: ``foxglove.open_mcap`` + ``foxglove.Channel(...).log(data, log_time=stamp)``
  (publish time = log time: the SDK takes no publish time).
- ``recorder``: ``McapRecorder.publish`` of the typed records (validation, ``cdr_pack`` and
  the foxglove writer, the file thread included), what the service pays per message.
- ``recorder_service_records``: the same with the records as the service builds them (numpy
  arrays for counts, status, positions, forces, psi and the wrenches: ``service_cycle``);
  ``recorder_us_per_sample`` is its cost for one sample's seven topics.

The mcap writers write through the recorder's ``BackgroundFile`` (the disk in a thread of
its own); foxglove both to its own path (``foxglove``) and through the seekable
``BackgroundFile`` (``foxglove_background_file``, what the recorder does). Repeated
``--repeats`` times, interleaved; the minimum and the median per message are reported.

    .venv/bin/python benchmarks/bench_mcap_writer.py [--seconds 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import io
import json
import random
import statistics
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

# one 1 kHz cycle of every per-sample topic with sensor-like noise: bench_logging's
from bench_logging import cycle
from continuum_wrench.logging import McapRecorder, RecordingInfo
from continuum_wrench.logging.background_file import BackgroundFile
from continuum_wrench.logging.topics import TOPICS

CHUNK = 128 * 1024


_MESSAGE_HEADER = struct.Struct("<BQHIQQ")


class _OldFastPath:
    """The pre-issue-17 fast path (private mcap state), kept here as the baseline only."""

    def __init__(self, writer: Writer) -> None:
        self.stats = writer._Writer__statistics  # type: ignore[attr-defined]
        self.chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        self.finalize = writer._Writer__maybe_finalize_chunk  # type: ignore[attr-defined]
        assert isinstance(self.chunk.record_writer._buffer, io.BytesIO)

    def add(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        st, cb = self.stats, self.chunk
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(_MESSAGE_HEADER.pack(5, 22 + len(data), channel_id, sequence, log_time, log_time))
        buf.write(data)
        self.finalize()


Stream = list[tuple[str, int, Any]]


def _mcap_writer(path: Path, private: bool, stream: Stream) -> float:
    f = BackgroundFile(path)
    w = Writer(f, chunk_size=CHUNK, compression=CompressionType.ZSTD)
    w.start(profile="ros2", library="bench")
    cids: dict[str, int] = {}
    for t, s in TOPICS.items():
        sid = w.register_schema(s.schema_name, "ros2msg", s.msgdef.encode())
        cids[t] = w.register_channel(t, "cdr", sid, {"offered_qos_profiles": ""})
    fast = _OldFastPath(w) if private else None
    seq: dict[str, int] = dict.fromkeys(TOPICS, 0)
    now = time.time_ns
    t0 = time.perf_counter()
    for topic, stamp, data in stream:
        n = seq[topic]
        seq[topic] = n + 1
        if fast is not None:
            fast.add(cids[topic], stamp, data, n)
        else:
            w.add_message(cids[topic], stamp, data, now(), n)
    w.finish()
    f.close()
    return time.perf_counter() - t0


def _foxglove(path: Path, stream: Stream, background: bool = False) -> float:
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    ctx = foxglove.Context()
    opts = MCAPWriteOptions(
        compression=MCAPCompression.Zstd, profile="ros2", chunk_size=CHUNK, compression_threads=0
    )
    out = BackgroundFile(path) if background else path
    writer = foxglove.open_mcap(out, allow_overwrite=True, context=ctx, writer_options=opts)
    chans = {
        t: foxglove.Channel(
            t,
            schema=foxglove.Schema(name=s.schema_name, encoding="ros2msg", data=s.msgdef.encode()),
            message_encoding="cdr",
            context=ctx,
            metadata={"offered_qos_profiles": ""},
        )
        for t, s in TOPICS.items()
    }
    log = {t: c.log for t, c in chans.items()}
    t0 = time.perf_counter()
    for topic, stamp, data in stream:
        log[topic](data, log_time=stamp)
    writer.close()
    if isinstance(out, BackgroundFile):
        out.close()
    return time.perf_counter() - t0


def service_cycle(i: int, stamp: int, rnd: random.Random) -> dict[str, Any]:
    """One cycle's typed records as the service publishes them (numpy arrays where it
    has them: ``Sample.counts``/``status``/``forces_n``, positions, psi, the estimate)."""
    import numpy as np

    c = cycle(i, stamp, rnd)
    out: dict[str, Any] = {}
    for topic, r in c.items():
        r = dict(r)
        for k, v in r.items():
            if isinstance(v, list) and v and not isinstance(v[0], str):
                dtype = {"counts": np.int64, "status": np.uint8}.get(k, np.float64)
                r[k] = np.asarray(v, dtype=dtype)
        out[topic] = TOPICS[topic].coerce(r)
    return out


#: CPU time of the publishing thread per recorder run (s): what the loop pays, less
#: sensitive than wall time to other processes on a shared machine
THREAD_CPU: dict[str, list[float]] = {}


def _recorder(path: Path, stream: Stream, label: str = "recorder") -> float:
    rec = McapRecorder(path, RecordingInfo(robot_config_toml="[robot]\n" * 20))
    t0 = time.perf_counter()
    c0 = time.thread_time()
    for topic, stamp, r in stream:
        rec.publish(topic, stamp, r)
    THREAD_CPU.setdefault(label, []).append(time.thread_time() - c0)
    rec.close()
    return time.perf_counter() - t0


def _check_same_messages(paths: dict[str, Path]) -> bool:
    """Every writer's file holds the same (topic, log time, sequence, bytes)."""
    from mcap.reader import make_reader

    seen = []
    for p in paths.values():
        with open(p, "rb") as fh:
            seen.append(
                [
                    (c.topic, m.log_time, bytes(m.data))
                    for _, c, m in make_reader(fh).iter_messages(log_time_order=False)
                ]
            )
    return all(s == seen[0] for s in seen)


BASELINE_COMMIT = "dc4e1f4"  # before the recorder's per-sample path was cut


def _service_stream(n: int) -> Stream:
    rnd = random.Random(1)
    service: Stream = []
    for i in range(n):
        stamp = 1_700_000_000 * 10**9 + i * 10**6
        for topic, r in service_cycle(i, stamp, rnd).items():
            service.append((topic, stamp, r))
    return service


def _recorder_only(seconds: float, repeats: int) -> int:
    """Print the recorder's publishing-thread CPU per sample (service-like records)."""
    n = int(seconds * 1000)
    service = _service_stream(n)
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            _recorder(Path(d) / "r.mcap", service, "service")
    cpu = min(THREAD_CPU["service"]) / n * 1e6
    print(json.dumps({"recorder_thread_cpu_us_per_sample": round(cpu, 1)}))
    return 0


def _baseline(commit: str, seconds: float, repeats: int) -> dict[str, Any]:
    """This benchmark's recorder figure with the package at ``commit`` (git history)."""
    import os
    import subprocess

    root = Path(__file__).resolve().parents[1]
    d = Path(tempfile.mkdtemp(prefix="bench_mcap_baseline_"))
    more = ["--repeats", str(repeats)]
    try:
        tar = subprocess.run(
            ["git", "archive", commit, "src"], cwd=root, check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(d)], input=tar, check=True)
        res = subprocess.run(
            [sys.executable, __file__, "--recorder-only", "--seconds", str(seconds), *more],
            env={**os.environ, "PYTHONPATH": f"{d / 'src'}{os.pathsep}{Path(__file__).parent}"},
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError) as exc:
        return {"commit": commit, "skipped": str(exc)}
    return {"commit": commit, **json.loads(res.stdout.strip().splitlines()[-1])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds at 1 kHz")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--baseline-commit",
        default=BASELINE_COMMIT,
        help="also measure the recorder of this commit (git history, a child process); "
        "'none' to skip",
    )
    p.add_argument("--recorder-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.recorder_only:  # the child that measures a baseline tree's recorder
        return _recorder_only(args.seconds, args.repeats)
    rnd = random.Random(1)
    n = int(args.seconds * 1000)
    stream: Stream = []
    for i in range(n):
        stamp = 1_700_000_000 * 10**9 + i * 10**6
        for topic, r in cycle(i, stamp, rnd).items():
            stream.append((topic, stamp, TOPICS[topic].coerce(r)))

    def pack_only(_path: Path) -> float:
        t0 = time.perf_counter()
        for topic, stamp, r in stream:
            TOPICS[topic].cdr_pack(stamp, r)
        return time.perf_counter() - t0

    service = _service_stream(n)
    packed: Stream = [(t, st, TOPICS[t].cdr_pack(st, r)) for t, st, r in stream]
    runs: dict[str, Callable[[Path], float]] = {
        "cdr_pack_only": pack_only,
        "private_fast_path": lambda path: _mcap_writer(path, True, packed),
        "mcap_public": lambda path: _mcap_writer(path, False, packed),
        "foxglove": lambda path: _foxglove(path, packed),
        "foxglove_background_file": lambda path: _foxglove(path, packed, background=True),
        "recorder": lambda path: _recorder(path, stream),
        "recorder_service_records": lambda path: _recorder(path, service, "service"),
    }
    us: dict[str, list[float]] = {k: [] for k in runs}
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as d:
        paths = {k: Path(d) / f"{k}.mcap" for k in runs}
        for _ in range(args.repeats):
            for k, run in runs.items():
                us[k].append(run(paths[k]) / len(stream) * 1e6)
                if paths[k].exists():
                    sizes[k] = paths[k].stat().st_size
        same = _check_same_messages({k: v for k, v in paths.items() if k in sizes})
    out = {
        "python": sys.version.split()[0],
        "messages": len(stream),
        "topics_per_cycle": len({t for t, _, _ in stream}),
        "us_per_msg_min": {k: round(min(v), 2) for k, v in us.items()},
        "us_per_msg_median": {k: round(statistics.median(v), 2) for k, v in us.items()},
        "recorder_us_per_sample": round(min(us["recorder_service_records"]) * len(stream) / n, 1),
        # the publishing thread's CPU per sample (seven topics), service-like records
        "recorder_thread_cpu_us_per_sample": round(min(THREAD_CPU["service"]) / n * 1e6, 1),
        "file_bytes": sizes,
        "same_messages_in_every_file": same,
    }
    if args.baseline_commit != "none":
        # interleaved with this tree's recorder, one run each at a time: the load changes
        base: list[dict[str, Any]] = []
        with tempfile.TemporaryDirectory() as d:
            for _ in range(args.repeats):
                base.append(_baseline(args.baseline_commit, args.seconds, 1))
                _recorder(Path(d) / "r.mcap", service, "interleaved")
        cpus = [b["recorder_thread_cpu_us_per_sample"] for b in base if "skipped" not in b]
        out["recorder_thread_cpu_us_per_sample_interleaved"] = {
            "this": round(min(THREAD_CPU["interleaved"]) / n * 1e6, 1),
            "baseline": min(cpus) if cpus else None,
            "baseline_commit": args.baseline_commit,
        }
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
