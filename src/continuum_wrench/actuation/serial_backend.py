"""Serial driver: pyserial port + COBS/CRC-16 framing. Raw I/O only."""

from __future__ import annotations

import asyncio
import contextlib
import os
import time

import serial

from continuum_wrench.actuation.backend import (
    LOCKSTEP_SAMPLE_TIMEOUT_S,
    Backend,
    BackendConfig,
    ClockNs,
)
from continuum_wrench.actuation.link_budget import LinkBudget, serial_budget
from continuum_wrench.actuation.messages import Message
from continuum_wrench.actuation.serial_codec import SerialCodec, SerialDeframer
from continuum_wrench.errors import BackendUnavailableError, DisconnectedError

__all__ = ["WRITE_TIMEOUT_S", "SerialBackend"]

#: most reads of the port when the send side found it gone (each takes all that waits)
DRAIN_MAX_READS = 64
#: a write the port does not take within this is a link gone (real time; the write waits
#: in the event loop, not blocking it)
WRITE_TIMEOUT_S = 0.1


class SerialBackend(Backend):
    """A bench controller board on a serial port (``serial:///dev/ttyACM0?baud=N``)."""

    def __init__(
        self,
        port: str,
        *,
        baud: int = 1_000_000,
        config: BackendConfig | None = None,
        clock_ns: ClockNs = time.monotonic_ns,
    ) -> None:
        super().__init__(config, clock_ns=clock_ns)
        self.port, self.baud = port, baud
        self.codec = SerialCodec(self.config.n_segments)
        self.deframer = SerialDeframer()
        self.url = f"serial://{port}?baud={baud}"
        self._ser: serial.Serial | None = None
        self._chunks: asyncio.Queue[bytes | DisconnectedError] | None = None
        self._tx_lock = asyncio.Lock()
        self._tx_closed: asyncio.Future[None] | None = None
        self._tx_partial = False
        self._write_timeout_s = WRITE_TIMEOUT_S

    def _budget(self) -> LinkBudget:
        return serial_budget(self.config.rates, baud=self.baud)  # type: ignore[arg-type]

    async def _open_link(self) -> None:
        self.deframer = SerialDeframer()
        self._tx_lock = asyncio.Lock()  # this event loop's
        self._tx_closed = asyncio.get_running_loop().create_future()
        self._tx_partial = False
        try:
            # a board on a virtual clock may be slow without being gone: it only slows time
            self._write_timeout_s = (
                WRITE_TIMEOUT_S if self.lockstep is None else LOCKSTEP_SAMPLE_TIMEOUT_S
            )
            ser = serial.Serial(self.port, baudrate=self.baud, timeout=0, write_timeout=0)
            os.set_blocking(ser.fileno(), False)  # writes wait in the event loop (``_send``)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BackendUnavailableError(
                f"{self.url}: cannot open the port ({exc}); check the cable, the device "
                "path and permissions (add your user to the 'dialout' group)"
            ) from exc
        ser.reset_input_buffer()
        self._ser = ser
        self._chunks = asyncio.Queue()
        asyncio.get_running_loop().add_reader(ser.fileno(), self._on_readable)

    def _on_readable(self) -> int:
        """Read and deliver what the port holds; returns the number of bytes read."""
        # bytes are decoded and handled right here, in the loop's reader callback: no
        # queue hand-over to a receiver task per chunk
        ser, q = self._ser, self._chunks
        if ser is None or q is None:
            return 0
        try:
            data = ser.read(ser.in_waiting or 1)
        except (serial.SerialException, OSError) as exc:
            self._drop_reader()
            q.put_nowait(DisconnectedError(f"{self.url}: read failed: {exc}"))
            return 0
        if data:
            self._deliver(self.deframer.feed(data))
        return len(data)

    def _drain_receive(self) -> None:
        # what the port still holds (the board's last frames), until it is empty or fails;
        # bounded: a board that goes on sending cannot keep the caller here
        for _ in range(DRAIN_MAX_READS):
            ser = self._ser
            if ser is None:
                return
            try:
                if not ser.in_waiting:
                    return
            except (serial.SerialException, OSError):
                return
            if not self._on_readable():
                return

    def _drop_reader(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._ser.fileno())

    async def _close_link(self) -> None:
        self._drop_reader()
        closed = self._tx_closed
        if closed is not None and not closed.done():
            closed.set_result(None)  # a write that waits ends now, not at its timeout
        if self._ser is not None:
            with contextlib.suppress(Exception):  # the waiting write's, before the fd goes
                asyncio.get_running_loop().remove_writer(self._ser.fileno())
            with contextlib.suppress(serial.SerialException, OSError):
                self._ser.close()
            self._ser = None

    async def _send(self, msg: Message) -> None:
        """Write one message; a port that takes no data waits in the event loop (other
        tasks, the sample reads among them, go on), up to the write timeout.

        A frame cut short (the sender cancelled, or the write timed out, with part of it
        on the wire) is followed by a delimiter (0x00) before the next frame, so that the
        board drops the part and reads the next frame whole: a DISABLE after an aborted
        setpoint is not lost to a framing error."""
        data = self.codec.encode(msg)
        async with self._tx_lock:  # a message that waits keeps its place before the next
            ser = self._ser
            if ser is None:
                raise DisconnectedError(f"{self.url}: port is closed")
            try:
                fd = ser.fileno()
            except (serial.SerialException, OSError) as exc:
                raise DisconnectedError(f"{self.url}: port is closed ({exc})") from exc
            if self._tx_partial:
                data = b"\x00" + data
            written = 0
            try:
                while data:
                    try:
                        n = os.write(fd, data)  # non-blocking (``_open_link``)
                    except BlockingIOError:
                        n = 0
                    except OSError as exc:
                        raise DisconnectedError(f"{self.url}: write failed: {exc}") from exc
                    written += n
                    data = data[n:]
                    if data:
                        await self._writable(ser, fd)
            finally:
                if data and written:
                    self._tx_partial = True
                elif not data:
                    self._tx_partial = False

    async def _writable(self, ser: serial.Serial, fd: int) -> None:
        """Wait until the port takes data again; the link is lost at the write timeout or
        when it is closed meanwhile."""
        loop = asyncio.get_running_loop()
        ready = loop.create_future()
        closed = self._tx_closed
        loop.add_writer(fd, lambda: ready.done() or ready.set_result(None))
        try:
            waits = {ready} if closed is None else {ready, closed}
            done, _ = await asyncio.wait(
                waits, timeout=self._write_timeout_s, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            if self._ser is ser:
                with contextlib.suppress(Exception):
                    loop.remove_writer(fd)
            if not ready.done():
                ready.cancel()
        if self._ser is not ser or (closed is not None and closed in done):
            raise DisconnectedError(f"{self.url}: the port was closed while a write waited")
        if ready not in done:
            raise DisconnectedError(
                f"{self.url}: the port took no data for {self._write_timeout_s:g} s"
            )

    async def _receive(self, timeout_s: float) -> list[Message]:
        q = self._chunks
        if q is None:
            raise DisconnectedError(f"{self.url}: port is closed")
        # messages are delivered by _on_readable; this only waits for a failure of the port
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                raise await q.get()
        return []

    def _decoder_errors(self) -> dict[str, int]:
        s = self.deframer.stats
        return {
            "framing_errors": s.framing_errors,
            "checksum_errors": s.checksum_errors,
            "protocol_errors": s.protocol_errors,
        }
