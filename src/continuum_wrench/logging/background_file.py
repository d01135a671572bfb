"""A write-only file whose bytes a thread of its own hands to the OS (the recorder's file).

The thread that records never waits for the disk; the first OS error stops the writes and
is raised by the next call (see :class:`BackgroundFile`). It is seekable (the MCAP writer
goes back to fill in a chunk's length once the chunk is written): each write is queued with
its offset and written there (``os.pwrite``), in order.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

__all__ = ["CLOSE_TIMEOUT_S", "MAX_WRITE_BACKLOG_BYTES", "BackgroundFile"]

#: bytes a recorder may have waiting for its file thread before it drops records instead
#: (about half a minute of a 1 kHz recording: a disk that stalls that long is failing)
MAX_WRITE_BACKLOG_BYTES = 16 * 1024 * 1024
#: how long closing a recording waits for a disk that takes no data at all
CLOSE_TIMEOUT_S = 30.0


class BackgroundFile:
    """A write-only file whose bytes a thread of its own hands to the OS, in order.

    ``write`` queues the bytes and returns at once, so the thread that records (the
    acquisition loop, through ``IdleTimeSink``) never waits for the disk. Short writes are
    retried. The first OS error (ENOSPC, EFBIG, EIO...) stops the thread: nothing after it
    is written, and the next ``write``/``flush``/``close`` raises it. ``backlog`` is the
    number of bytes still waiting. ``seek`` moves the position the next ``write`` goes to
    (the writer patches a record it wrote before); ``size`` is the file's length once the
    queue is written.
    """

    def __init__(self, path: Path, on_thread_start: Callable[[], None] | None = None) -> None:
        self._on_thread_start = on_thread_start
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self.size = 0
        self.writes = 0
        self.backlog = 0
        self.unwritten = 0  # bytes accepted that never reached the file (after an error)
        self._queue: deque[tuple[int, bytes]] = deque()
        self._cv = threading.Condition()
        self._error: OSError | None = None
        #: True once a write failed (a plain attribute: the recorder looks at it per message)
        self.failing = False
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="mcap-file", daemon=True)
        self._thread.start()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def check(self) -> None:
        """Raise the error that stopped the writes, if any."""
        self._raise()

    @property
    def error(self) -> OSError | None:
        """The error that stopped the writes, or None."""
        return self._error if self.failing else None

    def write(self, data: bytes) -> int:
        """Queue ``data`` at the current position; after a write error the bytes are only
        counted (``unwritten``): the error is raised by ``flush`` / ``close`` / ``drain``
        and seen by the recorder through :attr:`error`, not thrown into the MCAP writer."""
        b = bytes(data)
        with self._cv:
            if self._error is None:  # else stopped: counted in ``unwritten``
                self._queue.append((self._pos, b))
                self.backlog += len(b)
                self._cv.notify()
            else:
                self.unwritten += len(b)
        self._pos += len(b)
        self.size = max(self.size, self._pos)
        self.writes += 1
        return len(b)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        """Move the position of the next write (SEEK_SET, SEEK_CUR, SEEK_END); the new one."""
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self._pos, os.SEEK_END: self.size}[whence]
        if base + offset < 0:
            raise OSError(errno.EINVAL, "negative seek position")
        self._pos = base + offset
        return self._pos

    def seekable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def _run(self) -> None:
        if self._on_thread_start is not None:
            self._on_thread_start()
        fd = self._fd
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait()
                if not self._queue:
                    return
                at, data = self._queue[0]
            try:
                view = memoryview(data)
                while view:
                    n = os.pwrite(fd, view, at)
                    view = view[n:]
                    at += n
            except BaseException as exc:
                err = exc if isinstance(exc, OSError) else OSError(f"file thread: {exc!r}")
                with self._cv:
                    self._error = err
                    self.failing = True
                    self.unwritten += self.backlog  # never reaches the disk: reported
                    self._queue.clear()
                    self.backlog = 0
                    self._cv.notify_all()
                return
            with self._cv:
                self._queue.popleft()
                self.backlog -= len(data)
                self._cv.notify_all()

    def tell(self) -> int:
        """The position of the next write."""
        return self._pos

    def flush(self) -> None:
        """Nothing to do (the thread writes by itself): the MCAP writer calls it."""

    def drain(self, timeout_s: float | None = None) -> None:
        """Wait until every queued byte has been handed to the OS (or the writes stopped)."""
        with self._cv:
            self._cv.wait_for(lambda: self.backlog == 0 or self._error is not None, timeout_s)
        self._raise()

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> None:
        """Write what is queued, stop the thread and close the file; raises a write error.

        A disk that takes nothing for ``timeout_s`` is an error (ETIMEDOUT): the thread is
        left behind with its file descriptor rather than hang the caller."""
        if self._fd < 0:
            return
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        deadline = time.monotonic() + timeout_s
        last = self.backlog
        while True:
            self._thread.join(0.5)
            if not self._thread.is_alive():
                break
            now = time.monotonic()
            if self.backlog != last:  # still writing: wait on
                last, deadline = self.backlog, now + timeout_s
            elif now >= deadline:
                self._fd = -1
                self.failing = True
                self._error = self._error or OSError(
                    errno.ETIMEDOUT, f"the disk took no data for {timeout_s:.0f} s"
                )
                self._raise()
        fd, self._fd = self._fd, -1
        os.close(fd)
        self._raise()
