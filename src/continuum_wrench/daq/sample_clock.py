"""One time stamp per sample: the device's sample time mapped to the system clock.

A batch of samples read at once shares one host arrival stamp, and the host's clock is
monotonic (it starts near 0, which a ROS 2 or Foxglove viewer shows as 1970). The device
itself samples on a steady period, so sample ``k`` was taken at ``k * period`` on the
device's clock. :class:`SampleClock` maps that device time to the host's clock with a
minimum-delay filter, the way NTP and PTP servos do:

- every arrival is the sample time plus an offset plus a delay that is never negative, so
  ``seen = arrival - k * period`` is the offset plus a delay, and its lower envelope is the
  offset plus the link's smallest delay;
- the envelope is a line: its level is the lowest ``seen`` so far (a sample below the line
  moves the line down to it), its slope the clocks' relative drift, the median slope
  between the lowest ``seen`` of the last blocks of samples (half a second each at 1 kHz),
  bounded by ``drift_ppm``; the level rises no faster than that bound, so a stall of the
  host (a block whose every sample waited) does not lift the stamps; a device clock slower
  than the host's (whose offset grows) is followed as well as a faster one, without the
  saw-tooth of a leaking minimum;
- a sequence that goes back (the board restarted, or a new host was granted tick 0) starts
  the filter again and counts a reset.

The host stamp is then moved onto the system clock by the offset between the system and the
monotonic clock, measured once when the clock is made (:func:`wall_offset_ns`). Stamps are
strictly increasing; the filter's quality (the apparent delay's percentiles, resets, steps)
goes into the recording's metadata (:meth:`SampleClock.quality`).
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["SEQ_MODULUS", "SampleClock", "SampleClockQuality", "wall_offset_ns"]

#: the wire's sample sequence is 16 bits (docs/protocol.md)
SEQ_MODULUS = 1 << 16
#: a jump forward by more than this many samples is taken as a restart, not as lost samples
_MAX_FORWARD = SEQ_MODULUS // 2
#: delays kept for the quality figures (a ring: the last ten seconds at 1 kHz)
_DELAY_WINDOW = 10_000
#: the slope is taken over this many blocks (four seconds at 1 kHz)
_BASELINE_BLOCKS = 8
#: blocks in a row whose low is left out as a host stall before it is taken as the
#: device's time moving (two seconds at 1 kHz)
_STALL_BLOCKS = 4


def wall_offset_ns(clock: Callable[[], int] = time.monotonic_ns, pairs: int = 5) -> int:
    """``time.time_ns() - clock()`` (the monotonic clock by default, or a link's own, a
    simulated board's virtual time), from the tightest of ``pairs`` readings."""
    best: tuple[int, int] | None = None
    for _ in range(max(1, pairs)):
        c0 = clock()
        w = time.time_ns()
        c1 = clock()
        if best is None or c1 - c0 < best[0]:
            best = (c1 - c0, w - (c0 + c1) // 2)
    assert best is not None
    return best[1]


@dataclass(frozen=True, slots=True)
class SampleClockQuality:
    """How well the device's sample times were tied to the host's clock."""

    method: str
    period_ns: int
    drift_ppm: float
    samples: int
    resets: int
    #: stamps moved forward to keep them strictly increasing (the filter stepped back)
    clamped: int
    #: arrival - stamp over the last samples: the delay each sample saw beyond the smallest
    delay_p50_ns: int
    delay_p99_ns: int
    delay_max_ns: int
    #: system clock - monotonic clock, added to every host stamp
    wall_offset_ns: int

    def as_dict(self) -> dict[str, int | float | str]:
        """The figures under their own names (the recording's metadata takes strings)."""
        return {
            "method": self.method,
            "period_ns": self.period_ns,
            "drift_ppm": self.drift_ppm,
            "samples": self.samples,
            "resets": self.resets,
            "clamped": self.clamped,
            "delay_p50_ns": self.delay_p50_ns,
            "delay_p99_ns": self.delay_p99_ns,
            "delay_max_ns": self.delay_max_ns,
            "wall_offset_ns": self.wall_offset_ns,
        }


class SampleClock:
    """Stamps each sample at its device time on the system clock (minimum-delay filter)."""

    def __init__(
        self,
        period_ns: int,
        *,
        drift_ppm: float = 500.0,
        block: int = 500,
        wall_offset: int | None = None,
    ) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {period_ns}")
        if not 0.0 <= drift_ppm <= 1e5:
            raise ValueError(f"drift_ppm must be in [0, 1e5], got {drift_ppm}")
        if block < 2:
            raise ValueError(f"block must be at least 2 samples, got {block}")
        self.period_ns = int(period_ns)
        self.drift_ppm = float(drift_ppm)
        self.block = int(block)
        self.wall_offset_ns = wall_offset_ns() if wall_offset is None else int(wall_offset)
        self._max_skew = self.period_ns * self.drift_ppm * 1e-6  # ns of offset per sample
        self._last_seq: int | None = None
        self._last_stamp: int | None = None
        self._delays = array("q")
        self._next = 0
        self.samples = 0
        self.resets = 0
        self.clamped = 0
        self._start()

    def _start(self) -> None:
        self._k = 0  # unwrapped sample count since the last (re)start
        self._anchor_k = 0  # the envelope line passes through (anchor_k, anchor)
        self._anchor = float("inf")
        self._skew = 0.0  # its slope, ns of offset per sample
        self._block_min = float("inf")  # lowest seen in the current block, and where
        self._block_k = 0
        self._block_start = 0
        #: the low points of the last finished blocks (the slope's baseline)
        self._lows: deque[tuple[int, float]] = deque(maxlen=_BASELINE_BLOCKS + 1)
        self._stalled = 0

    def stamp(self, seq: int, arrival_ns: int) -> int:
        """The system-clock stamp (ns) of sample ``seq`` (16-bit) that arrived at ``arrival_ns``.

        ``arrival_ns`` is on the host's monotonic clock (or a simulated board's time).
        """
        seq %= SEQ_MODULUS
        if self._last_seq is not None:
            step = (seq - self._last_seq) % SEQ_MODULUS
            if step == 0 or step > _MAX_FORWARD:
                self.resets += 1
                self._start()
            else:
                self._k += step
        self._last_seq = seq
        k = self._k
        seen = float(arrival_ns - k * self.period_ns)
        line = self._anchor + self._skew * (k - self._anchor_k)
        if seen < line:  # a sample below the envelope: the line comes down to it
            self._anchor_k, self._anchor, line = k, seen, seen
        if seen < self._block_min:
            self._block_min, self._block_k = seen, k
        if k - self._block_start >= self.block:
            self._end_block()
        host = k * self.period_ns + round(line)
        delay = arrival_ns - host
        if len(self._delays) < _DELAY_WINDOW:
            self._delays.append(delay)
        else:
            self._delays[self._next] = delay
            self._next = (self._next + 1) % _DELAY_WINDOW
        out = host + self.wall_offset_ns
        if self._last_stamp is not None and out <= self._last_stamp:
            out = self._last_stamp + 1
            self.clamped += 1
        self._last_stamp = out
        self.samples += 1
        return out

    def _end_block(self) -> None:
        """A block's lowest point: with earlier blocks' it gives the drift (the slope).

        A block whose low lies above what the line plus the largest drift allows is a stall
        of the host (every sample of it waited): it is left out, unless
        ``_STALL_BLOCKS`` in a row are, which is then the device's time itself moving. The
        slope is the median of the slopes between every two of the kept lows (Theil-Sen),
        bounded by ``drift_ppm``; the line goes through the newest kept low with it.
        """
        k, low = self._block_k, self._block_min
        self._block_min, self._block_k, self._block_start = float("inf"), self._k, self._k
        if math.isinf(self._anchor):  # nothing seen yet
            return
        cap = self._anchor + self._skew * (k - self._anchor_k)
        cap += self._max_skew * abs(k - self._anchor_k)
        if low > cap + self.period_ns * 1e-3 and self._stalled < _STALL_BLOCKS:
            self._stalled += 1
            return
        self._stalled = 0
        self._lows.append((k, low))
        lows = list(self._lows)
        slopes = sorted(
            (q[1] - p[1]) / (q[0] - p[0])
            for i, p in enumerate(lows)
            for q in lows[i + 1 :]
            if q[0] > p[0]
        )
        if slopes:
            mid = len(slopes) // 2
            skew = slopes[mid] if len(slopes) % 2 else 0.5 * (slopes[mid - 1] + slopes[mid])
            self._skew = max(-self._max_skew, min(self._max_skew, skew))
        self._anchor_k, self._anchor = k, min(low, cap)

    def quality(self) -> SampleClockQuality:
        """The filter's figures so far."""
        d = sorted(self._delays)

        def pct(q: float) -> int:
            return int(d[min(len(d) - 1, int(q * (len(d) - 1) + 0.5))]) if d else 0

        return SampleClockQuality(
            method="min-delay",
            period_ns=self.period_ns,
            drift_ppm=self.drift_ppm,
            samples=self.samples,
            resets=self.resets,
            clamped=self.clamped,
            delay_p50_ns=pct(0.5),
            delay_p99_ns=pct(0.99),
            delay_max_ns=int(d[-1]) if d else 0,
            wall_offset_ns=self.wall_offset_ns,
        )
