"""The acquisition service on ``sim://`` with its recording on a disk that fills up.

Usage: python service_child.py OUT.mcap LIMIT_BYTES DURATION_S

A file-size limit (``RLIMIT_FSIZE``, SIGXFSZ ignored, so that a write past it fails with
EFBIG as a full disk fails with ENOSPC) makes the MCAP recorder's own write fail part way
through the run: the real path of a write error. The limit applies to this process and its
children (the simulated board's, which write no file). Prints one JSON line: the run's
summary and, in publishing order, every sample's seq and every event's code as an extra sink
saw them (the recorder is stopped by then, so its file cannot tell where the event was).
"""

from __future__ import annotations

import asyncio
import json
import resource
import signal
import sys
from pathlib import Path
from typing import Any

from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig


class Collector:
    """Extra sink: the sample seqs and event codes, in the order the service published."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, Any]] = []
        self.texts: dict[int, str] = {}  # row index -> the event's text

    def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        if topic == "/loadcell/raw":
            self.rows.append(("s", int(record["seq"])))
        elif topic == "/events":
            self.texts[len(self.rows)] = str(record["text"])
            self.rows.append(("e", str(record["code"])))

    def close(self) -> None:
        return None


def main() -> None:
    out, limit, duration = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    col = Collector()
    summary = asyncio.run(
        run_service(
            RunOptions(
                backend_url="sim://",
                record_path=out,
                duration_s=duration,
                extra_sinks=[col],
                status=False,
                signals=False,
                loop_cpu=None,
                # a stall of the shared test machine is not what this run is about
                supervisor=Supervisor(SupervisorConfig(stale_after_s=2.0)),
            )
        )
    )
    print(json.dumps({"summary": summary, "rows": col.rows}, default=str), flush=True)


if __name__ == "__main__":
    main()
