"""Many recordings re-estimated at once: ``replay A.mcap B.mcap ... --jobs N | --dask ADDR``.

Each log is one :func:`~continuum_wrench.daq.replay.replay` in a process of its own (a
:class:`concurrent.futures.ProcessPoolExecutor` here, or the workers of a Dask distributed
cluster, which must see the same paths), with the same calibration and robot overrides.
The result is one table across the logs: per log its samples, how many estimates are
bit-for-bit the recorded ones and, where the recording holds the simulator's truth, the
error statistics against it; ``elapsed_s`` is the whole job's. A log that fails does not
stop the others: its row carries the error, and the job as a whole reports it (the command
exits non-zero).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path
from typing import Any

from continuum_wrench.daq.replay import ReplayOptions, replay
from continuum_wrench.errors import ContinuumWrenchError, InputError

__all__ = ["CLUSTER_EXTRA_HINT", "ReplayJobResult", "replay_many"]

CLUSTER_EXTRA_HINT = "pip install 'continuum-wrench[cluster]' (dask.distributed)"

#: the per-log figures copied into the table (the rest stays in each log's summary)
_ROW_KEYS = ("samples", "compared", "bit_exact", "max_abs_diff", "log_span_s", "elapsed_s")

ReplayJobResult = dict[str, Any]


def _one(options: ReplayOptions) -> dict[str, Any]:
    """One log, in a worker: its summary, or the error that stopped it (typed, one line)."""
    try:
        summary = replay(options)
    except ContinuumWrenchError as exc:
        return {"input": str(options.input_path), "error": f"{type(exc).__name__}: {exc}"}
    except OSError as exc:
        return {"input": str(options.input_path), "error": f"{type(exc).__name__}: {exc}"}
    return summary


def _result(fut: Any, options: ReplayOptions) -> dict[str, Any]:
    """A worker's summary, or its log's row with the error that took the worker down (a
    crash, a killed process): the other logs' rows are kept."""
    try:
        return fut.result()
    except Exception as exc:
        return {"input": str(options.input_path), "error": f"{type(exc).__name__}: {exc}"}


def _row(summary: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"input": summary["input"], "error": summary.get("error")}
    for key in _ROW_KEYS:
        row[key] = summary.get(key)
    truth = summary.get("truth")
    row["truth"] = truth if truth else None
    row["out"] = summary.get("out")
    return row


def _outputs(paths: Sequence[Path], out_dir: Path | None) -> list[Path | None]:
    if out_dir is None:
        return [None] * len(paths)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"--out {out_dir}: with several logs --out names a directory")
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [p.stem for p in paths]
    if len(set(names)) != len(names):
        raise InputError("--out: two logs have the same file name; their outputs would clash")
    return [out_dir / f"{name}.replay.mcap" for name in names]


def replay_many(
    paths: Sequence[Path],
    options: ReplayOptions,
    *,
    jobs: int = 1,
    dask_address: str | None = None,
    out_dir: Path | None = None,
    on_done: Callable[[int, int], None] | None = None,
) -> ReplayJobResult:
    """Replay every log in ``paths`` with ``options``'s overrides; one table across them.

    Args:
        paths: the recordings (each must exist; the workers of a cluster must see them).
        options: the overrides every log gets (calibration, robot, ``force_calibration``);
            its ``input_path`` and ``out_path`` are replaced per log, and a live view is
            refused (one view cannot show several logs).
        jobs: worker processes on this machine (1..64); ignored with ``dask_address``.
        dask_address: a Dask distributed scheduler (``tcp://HOST:8786``) to run on instead.
        out_dir: write each log's replayed topics to ``out_dir/<name>.replay.mcap``.
        on_done: called with (logs done, logs) as each finishes (progress).
    """
    if not paths:
        raise InputError("replay: no recording given")
    if options.view or options.save_view_path is not None:
        raise InputError("replay: --view/--save-view show one log; give one recording")
    if not 1 <= jobs <= 64:
        raise InputError(f"--jobs must be in 1..64, got {jobs}")
    missing = [str(p) for p in paths if not Path(p).is_file()]
    if missing:
        raise InputError(f"replay: no such recording: {', '.join(missing)}")
    if out_dir is not None and len(paths) == 1 and not out_dir.is_dir():
        outs: list[Path | None] = [out_dir]  # one log: --out names its file, as for replay
    else:
        outs = _outputs(paths, out_dir)
    per_log = [
        replace(options, input_path=Path(p), out_path=o, progress=False, sinks=(), truth_stats=True)
        for p, o in zip(paths, outs, strict=True)
    ]
    t0 = time.monotonic()
    if dask_address is not None:
        summaries, engine, workers = _on_dask(dask_address, per_log, on_done)
    else:
        summaries, engine, workers = _on_processes(per_log, jobs, on_done)
    elapsed = time.monotonic() - t0
    rows = [_row(s) for s in summaries]
    failed = [r for r in rows if r["error"]]
    samples = sum(r["samples"] or 0 for r in rows)
    return {
        "logs": rows,
        "engine": engine,
        "workers": workers,
        "elapsed_s": elapsed,
        "samples": samples,
        "samples_per_s": samples / elapsed if elapsed > 0 else float("inf"),
        "bit_exact": sum(r["bit_exact"] or 0 for r in rows),
        "compared": sum(r["compared"] or 0 for r in rows),
        "failed": len(failed),
    }


def _on_processes(
    per_log: list[ReplayOptions], jobs: int, on_done: Callable[[int, int], None] | None
) -> tuple[list[dict[str, Any]], str, int]:
    n = len(per_log)
    workers = min(jobs, n)
    if workers == 1:
        out = []
        for k, o in enumerate(per_log):
            out.append(_one(o))
            if on_done:
                on_done(k + 1, n)
        return out, "processes", 1
    # forkserver: the workers do not inherit this process's threads or open files; the
    # server imports the replay (numpy, scipy, mcap) once and every worker forks from it
    if os.name == "posix":
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([__name__])
    else:
        ctx = multiprocessing.get_context("spawn")
    results: list[dict[str, Any] | None] = [None] * n
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(_one, o): k for k, o in enumerate(per_log)}
        for done, fut in enumerate(as_completed(futures), start=1):
            results[futures[fut]] = _result(fut, per_log[futures[fut]])
            if on_done:
                on_done(done, n)
    return [r for r in results if r is not None], "processes", workers


def _on_dask(
    address: str, per_log: list[ReplayOptions], on_done: Callable[[int, int], None] | None
) -> tuple[list[dict[str, Any]], str, int]:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as exc:
        raise InputError(f"--dask needs dask.distributed: {CLUSTER_EXTRA_HINT}") from exc
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--dask {address}: cannot reach the scheduler ({exc})") from exc
    with client:
        workers = len(client.scheduler_info().get("workers", {}))
        futures = client.map(_one, per_log, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        results: list[dict[str, Any] | None] = [None] * len(per_log)
        for done, fut in enumerate(dask_completed(futures), start=1):
            results[index[fut.key]] = _result(fut, per_log[index[fut.key]])
            if on_done:
                on_done(done, len(per_log))
    return [r for r in results if r is not None], "dask", workers
