"""A recording process for the crash tests: records every topic at about 1 kHz.

Usage: python recording_child.py kill OUT.mcap       (runs until killed)
       python recording_child.py fsize OUT.mcap LIMIT (RLIMIT_FSIZE; stops at the write error)
"""

from __future__ import annotations

import json
import resource
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from records import cycle

from continuum_wrench.logging import McapRecorder, QueuedSink, RecordingInfo

INFO = RecordingInfo(
    robot_config_toml="[robot]\nn_segments = 3\n",
    calibration_toml="[calibration]\ngain_n_per_count = 1e-4\n",
    run_params={"rate_hz": 1000, "backend": "sim://"},
)


def main() -> None:
    mode, out = sys.argv[1], sys.argv[2]
    stopped = threading.Event()
    if mode == "fsize":
        limit = int(sys.argv[3])
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    errors: list[str] = []

    def on_error(name: str, exc: BaseException) -> None:
        errors.append(f"{type(exc).__name__}: {exc}")
        stopped.set()

    rec = McapRecorder(out, INFO, chunk_size=64 * 1024, flush_interval_s=0.5)
    sink = QueuedSink(rec, 20_000, name="mcap", on_error=on_error)
    print("ready", flush=True)
    period = 1_000_000
    next_t = time.monotonic_ns()
    i = 0
    while not stopped.is_set() and i < 200_000:
        now = time.monotonic_ns()
        for topic, record in cycle(i, now).items():
            sink.publish(topic, now, record)
        if i % 50 == 0:
            print(f"stamp {now}", flush=True)
        i += 1
        next_t += period
        delay = next_t - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)  # pacing: records at 1 kHz, as the service does
    sink.close(5.0)  # drains the queue: nothing to wait for before it
    print(json.dumps({"errors": errors, "stats": sink.stats(), "cycles": i}), flush=True)


if __name__ == "__main__":
    main()
