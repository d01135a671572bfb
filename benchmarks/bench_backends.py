"""Sustained 1 kHz sampling through each simulated backend; host cost per sample.

For each of ``sim://`` and ``sim+serial://``: read samples for ``--seconds`` (default 60)
with motion disabled, count sequence gaps, frame errors and stalls, and measure the
host-side cost per sample of decode + convert (the codec decoding one sample's bytes /
frames and the Backend turning counts into a stamped, flagged Sample in newtons),
measured offline on recorded wire data so that it excludes waiting. The baseline in the
same run is the bare cost of ``numpy`` converting counts (what any design must pay).
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time

import numpy as np

from continuum_wrench.actuation.backend import Backend
from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder
from continuum_wrench.actuation.messages import LoadCellSample
from continuum_wrench.actuation.registry import open_backend
from continuum_wrench.actuation.serial_codec import SerialDeframer, encode_frame
from continuum_wrench.actuation.units import LoadCellCalibration


class _BenchPlant:
    """Constant preload per backbone (the physics is not what is measured here)."""

    def __init__(self, n_segments: int = 3, scenario: object = None) -> None:
        self.f = np.linspace(-1.0, 1.0, 3 * n_segments)

    def forces_n(self, t_ns: int, actuator_positions_m: np.ndarray) -> np.ndarray:
        return self.f + 1000.0 * actuator_positions_m


async def sustained(url: str, seconds: float) -> dict[str, object]:
    b = open_backend(url, plant_factory=_BenchPlant)
    intervals = []
    async with b:
        await b.read_sample()
        last = None
        end = time.monotonic() + seconds
        n = 0
        while time.monotonic() < end:
            s = await b.read_sample(timeout_s=1.0)
            if last is not None:
                intervals.append(s.stamp_ns - last)
            last = s.stamp_ns
            n += 1
        stats, emu = b.stats, b.emulator  # type: ignore[attr-defined]
    iv = np.array(intervals) / 1e3
    return {
        "samples": n,
        "samples_received": stats.samples,
        "rate_hz": n / seconds,
        "gaps": stats.gaps,
        "lost_samples": stats.lost_samples,
        "frame_errors": stats.frame_errors,
        "queue_overruns": stats.queue_overruns,
        "heartbeat_timeouts": stats.heartbeat_timeouts,
        "device_late_ticks": emu.stats.late_ticks,
        "device_overruns": emu.stats.overruns,
        "arrival_interval_us": {
            "median": float(np.median(iv)),
            "p99": float(np.percentile(iv, 99)),
            "max": float(iv.max()),
        },
    }


def _convert_cost(decode_one, n: int = 20000) -> float:
    """Microseconds per sample: decode_one() + the Backend's sample conversion."""

    class _Probe(Backend):  # only the conversion path of the real base class is used
        async def _open_link(self): ...
        async def _close_link(self): ...
        async def _send(self, msg): ...
        async def _receive(self, timeout_s):
            return []

        def _decoder_errors(self):
            return {}

        def _budget(self): ...

    b = _Probe()
    b._queue = asyncio.Queue(maxsize=n + 10)
    t0 = time.perf_counter()
    for _ in range(n):
        for m in decode_one():
            b._on_sample(m, 0)
    return (time.perf_counter() - t0) / n * 1e6


def host_costs() -> dict[str, float]:
    rng = np.random.default_rng(0)
    samples = [
        LoadCellSample(i, tuple(rng.integers(0, 4096, 9).tolist()), (0,) * 9) for i in range(256)
    ]
    codec = CanCodec(3)
    frames = [codec.encode(s) for s in samples]
    dec = CanDecoder(codec)
    it = iter(range(10**9))

    def can_one():
        out = []
        for f in frames[next(it) % 256]:
            out += dec.feed(f)
        return out

    wire = [encode_frame(s) for s in samples]
    deframer = SerialDeframer(synced=True)
    it2 = iter(range(10**9))

    def serial_one():
        return deframer.feed(wire[next(it2) % 256])

    cal = LoadCellCalibration()
    counts = np.array(samples[0].counts)
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        cal.to_n(counts)
    baseline = (time.perf_counter() - t0) / n * 1e6
    return {
        "baseline_numpy_convert_us": baseline,
        "can_decode_convert_us": _convert_cost(can_one),
        "serial_decode_convert_us": _convert_cost(serial_one),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    result: dict[str, object] = {"seconds": args.seconds, "host_cost": host_costs()}
    for url in ("sim://", "sim+serial://"):
        result[url] = asyncio.run(sustained(url, args.seconds))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
