"""One progress display for the long commands (bench, palpate, calibrate, replay, study).

Always on stderr, never on stdout (scripts parse ``--json`` from stdout):

- on a terminal, a `rich <https://rich.readthedocs.io>`_ bar with done/total, rate,
  elapsed time and ETA, redrawn in place;
- otherwise (a log file, a pipe, CI) plain lines, never a carriage return: one as soon
  as ``every_s`` seconds or ``every_fraction`` of the total have passed (the first ETA),
  then one whenever at least ``every_s`` seconds AND ``every_fraction`` of the total have
  passed since the last one (the rarer of the two rules), and one at the end of a run
  that did not fail (a failed one ends with the caller's error line alone);
- nothing at all when ``quiet`` (``--quiet``); errors are printed by the caller as ever.

The clock is injected (``clock``) so the periodic rule is tested without sleeping.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Any, TextIO

__all__ = ["Progress", "format_duration"]

#: plain lines: at least this long between two of them...
EVERY_S = 5.0
#: ...and at least this fraction of the total
EVERY_FRACTION = 0.1
#: the terminal bar is redrawn at most this often (s)
BAR_REFRESH_S = 0.1


def format_duration(seconds: float) -> str:
    """``75.2`` -> ``'1:15'``, ``3725`` -> ``'1:02:05'``, ``4.2`` -> ``'4 s'``; ``?`` if unknown."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    if seconds < 10:
        return f"{seconds:.1f} s" if seconds < 1 else f"{seconds:.0f} s"
    s = round(seconds)
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Progress of one command on stderr (module doc): a bar on a terminal, else lines.

    ``label`` starts every line (``bench``, ``replay``); ``total`` the number of steps
    (None: not known yet, :meth:`set_total` later; no ETA until then); ``unit`` names a
    step (``loads``, ``messages``). :meth:`update` sets the steps done, :meth:`advance`
    adds to them; both take an optional ``text`` saying what runs now. Use it as a
    context manager, or call :meth:`close` (which writes the last line).
    """

    def __init__(
        self,
        label: str,
        total: float | None = None,
        *,
        unit: str = "",
        quiet: bool = False,
        stream: TextIO | None = None,
        terminal: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
        every_s: float = EVERY_S,
        every_fraction: float = EVERY_FRACTION,
    ) -> None:
        self.label = label
        self.unit = unit
        self.quiet = quiet
        self._stream = stream
        self._clock = clock
        self.every_s = every_s
        self.every_fraction = every_fraction
        self.total = None if total is None else float(total)
        self.done = 0.0
        self.text = ""
        self._t0 = clock()
        self._last_line: tuple[float, float] | None = None  # (time, done) of the last line
        self._closed = False
        self._bar: Any = None
        self._task: Any = None
        out = self._out()
        if terminal is None:
            isatty = getattr(out, "isatty", None)
            terminal = bool(isatty and isatty())
        self.terminal = terminal and not quiet
        if self.terminal:
            self._start_bar(out)

    def _out(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    # ------------------------------------------------------------------ public
    def set_total(self, total: float | None) -> None:
        """The number of steps, once it is known (or when it changes)."""
        self.total = None if total is None else float(total)

    def update(self, done: float, text: str | None = None) -> None:
        """``done`` steps are done; ``text`` (if given) says what runs now. Cheap when
        nothing is to be drawn (replay calls it per message)."""
        self.done = done
        if text is not None:
            self.text = text
        if self.quiet or self._closed or self._bar is not None:
            return  # the bar reads done and text when it redraws (_sync)
        now = self._clock()
        if self._due(now):
            self._line(now)

    def advance(self, steps: float = 1, text: str | None = None) -> None:
        """``steps`` more steps are done (see :meth:`update`)."""
        self.update(self.done + steps, text)

    def note(self, text: str) -> None:
        """Say what runs now without a step done (a line only when one is due)."""
        self.update(self.done, text)

    def rate(self, now: float | None = None) -> float:
        """Steps per second, the mean so far (inf before any time passed)."""
        elapsed = (self._clock() if now is None else now) - self._t0
        return self.done / elapsed if elapsed > 0 else math.inf

    def eta_s(self, now: float | None = None) -> float:
        """Seconds left at the mean rate so far (inf while unknown)."""
        now = self._clock() if now is None else now
        if self.total is None or self.done <= 0:
            return math.inf
        elapsed = now - self._t0
        left = max(self.total - self.done, 0.0)
        return left * elapsed / self.done

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Take the bar off the terminal while the caller prompts the operator."""
        if self._bar is None:
            yield
            return
        self._bar.stop()
        try:
            yield
        finally:
            if not self._closed:
                self._bar.start()

    def close(self, failed: bool = False) -> None:
        """The last line (or the bar's final state); none when ``failed`` (the caller's
        error line says why); idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.stop()  # a last redraw (_sync) first
            return
        if not failed:
            self._line(self._clock(), final=True)

    async def __aenter__(self) -> Progress:
        return self  # also async: ``async with session, Progress(...) as bar``

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(failed=exc_type is not None)

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(failed=exc_type is not None)

    # ------------------------------------------------------------------ plain lines
    def _due(self, now: float) -> bool:
        if self.done <= 0:
            return False
        total = self.total if self.total is not None and self.total > 0 else None
        if self._last_line is None:  # the first ETA: after every_s OR every_fraction
            if now - self._t0 >= self.every_s:
                return True
            return total is not None and self.done / total >= self.every_fraction
        t, done = self._last_line
        if now - t < self.every_s:
            return False
        return total is None or (self.done - done) / total >= self.every_fraction

    def _line(self, now: float, final: bool = False) -> None:
        self._last_line = (now, self.done)
        elapsed = now - self._t0
        unit = f" {self.unit}" if self.unit else ""
        if self.total is not None and self.total > 0:
            pct = 100.0 * min(self.done / self.total, 1.0)
            count = f"{_n(self.done)}/{_n(self.total)}{unit} ({pct:.0f} %)"
        else:
            count = f"{_n(self.done)}{unit}"
        rate = self.rate(now)
        parts = [f"{self.label}: {count}"]
        if math.isfinite(rate) and self.done > 0:
            parts.append(f"{_rate(rate)}{unit}/s")
        parts.append(f"elapsed {format_duration(elapsed)}")
        if final:
            parts.append("done")
        else:
            parts.append(f"ETA {format_duration(self.eta_s(now))}")
        if self.text and not final:
            parts.append(self.text)
        out = self._out()
        out.write(", ".join(parts) + "\n")
        out.flush()

    # ------------------------------------------------------------------ the bar
    def _description(self) -> str:
        return f"{self.label}: {self.text}" if self.text else self.label

    def _sync(self) -> None:
        """Copy done, total and text into the bar (called by the bar before each redraw)."""
        if self._task is None:
            return
        self._bar.update(
            self._task, completed=self.done, total=self.total, description=self._description()
        )

    def _start_bar(self, out: TextIO) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            ProgressColumn,
            TextColumn,
            TimeElapsedColumn,
        )
        from rich.progress import Progress as RichProgress
        from rich.text import Text

        owner, unit = self, self.unit

        class Rate(ProgressColumn):  # the mean rate, as the plain lines give it
            def render(self, task: Any) -> Text:
                rate = owner.rate()
                text = f"{_rate(rate)} {unit}/s" if math.isfinite(rate) else f"? {unit}/s"
                return Text(text.replace(" /s", "/s"), style="progress.data.speed")

        class Eta(ProgressColumn):
            def render(self, task: Any) -> Text:
                return Text(f"ETA {format_duration(owner.eta_s())}", style="progress.remaining")

        class Bar(RichProgress):
            def get_renderables(self) -> Any:
                owner._sync()
                yield from super().get_renderables()

        self._bar = Bar(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            Rate(),
            TimeElapsedColumn(),
            Eta(),
            console=Console(file=out, force_terminal=True, stderr=out is sys.stderr),
            get_time=self._clock,
            refresh_per_second=1 / BAR_REFRESH_S,
            redirect_stdout=False,
            redirect_stderr=out is sys.stderr,
        )
        self._task = self._bar.add_task(self._description(), total=self.total)
        self._bar.start()


def _n(v: float) -> str:
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}"


def _rate(r: float) -> str:
    return f"{r:.3g}" if r < 1000 else f"{r:.0f}"
