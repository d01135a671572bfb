"""The simulated bench board behind a real pseudo-terminal (pyserial opens the slave)."""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty

from continuum_wrench.actuation.messages import Message
from continuum_wrench.actuation.serial_codec import SerialCodec, SerialDeframer
from continuum_wrench.sim_backend.devices.emulator import DeviceEmulator
from continuum_wrench.sim_backend.devices.model import DeviceModel

__all__ = ["SerialDeviceEmulator"]


class SerialDeviceEmulator(DeviceEmulator):
    """Board on the master side of ``os.openpty()``; :attr:`path` is the port to open.

    A pty has no baud rate, so with ``baud`` set the board paces its output to that many
    bits per second (8N1, 10 bits per byte); frames that would overflow ``tx_buffer_bytes``
    are dropped, and when the pty itself is full (nobody reading) the pending bytes are
    discarded, as a UART's would be; both count in ``stats.tx_overruns``.
    """

    def __init__(
        self,
        model: DeviceModel,
        *,
        baud: int | None = None,
        tx_buffer_bytes: int = 16384,
        **kwargs: object,
    ) -> None:
        super().__init__(model, **kwargs)  # type: ignore[arg-type]
        self.codec = SerialCodec(model.config.n_segments)
        self.deframer = SerialDeframer(synced=True)
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master: int | None = master
        self._slave: int | None = slave  # kept open so the pty survives host reconnects
        self.path = os.ttyname(slave)
        self.baud = baud
        # a delimiter first: a host that opens the port before the first frame is in step
        # with it (an unsynchronised reader discards everything up to the first delimiter)
        self._tx = bytearray(b"\x00")
        self._tx_limit = tx_buffer_bytes
        self._credit = 0.0
        self._fd_lock = threading.Lock()

    def _receive(self, timeout_s: float = 0.0) -> list[Message]:
        fd = self._master
        if fd is None:
            return []
        if timeout_s > 0:
            with contextlib.suppress(OSError, ValueError):
                select.select([fd], [], [], timeout_s)
        out: list[Message] = []
        while True:
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: nobody has the slave open right now
                if timeout_s > 0:
                    self._stop.wait(timeout_s)  # a hung-up pty polls readable: do not spin
                break
            if not data:
                break
            out += self.deframer.feed(data)
        self.stats.decode_errors = self.deframer.stats.errors
        return out

    def _send(self, msg: Message) -> bool:
        data, corrupted = self._corrupt(self.codec.encode(msg))
        if corrupted:
            self.stats.corrupted += 1
        if len(self._tx) + len(data) > self._tx_limit:
            self.stats.tx_overruns += 1
            return False
        self._tx += data
        return not corrupted

    def _flush(self) -> None:
        fd = self._master
        if fd is None or not self._tx:
            return
        n = len(self._tx)
        if self.baud:
            self._credit = min(
                self._credit + self.baud / 10 * self.model.config.sample_period_s,
                float(self._tx_limit),
            )
            n = min(n, int(self._credit))
        if n <= 0:
            return
        try:
            written = os.write(fd, bytes(self._tx[:n]))
        except BlockingIOError:
            # Nobody is reading the port: like a UART, the board's bytes go into the void
            # (they are not kept for a host that opens the port later).
            self.stats.tx_overruns += 1
            self._tx.clear()
            return
        except (InterruptedError, OSError):
            return
        del self._tx[:written]
        if self.baud:
            self._credit -= written

    def _close_transport(self) -> None:
        with self._fd_lock:
            fds = [self._master, self._slave]
            self._master = self._slave = None
        for fd in fds:
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
