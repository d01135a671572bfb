"""The simulated rig as CAN nodes on python-can's in-process virtual bus."""

from __future__ import annotations

import contextlib
import threading

import can

from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame
from continuum_wrench.actuation.messages import Message
from continuum_wrench.sim_backend.devices.emulator import DeviceEmulator
from continuum_wrench.sim_backend.devices.model import DeviceModel

__all__ = ["CanDeviceEmulator"]


class CanDeviceEmulator(DeviceEmulator):
    """Board + actuator nodes on ``can.Bus(interface="virtual", channel=channel)``.

    A corrupted frame on a real bus fails the CAN CRC and is destroyed by an error frame;
    so an injected corruption here means the frame never arrives (counted in
    ``stats.corrupted``), exactly what a host on a real bus would see.
    """

    def __init__(
        self,
        model: DeviceModel,
        channel: str,
        *,
        id_offset: int = 0,
        fd: bool = False,
        **kwargs: object,
    ) -> None:
        super().__init__(model, **kwargs)  # type: ignore[arg-type]
        self.channel = channel
        self.codec = CanCodec(model.config.n_segments, id_offset=id_offset, fd=fd)
        self.decoder = CanDecoder(self.codec)
        self._bus: can.BusABC | None = can.Bus(
            interface="virtual", channel=channel, receive_own_messages=False
        )
        self._bus_lock = threading.Lock()

    def _receive(self) -> list[Message]:
        bus = self._bus
        out: list[Message] = []
        if bus is None:
            return out
        while (m := bus.recv(timeout=0)) is not None:
            if m.is_error_frame or m.is_remote_frame:
                continue
            out += self.decoder.feed(CanFrame(m.arbitration_id, bytes(m.data), m.is_fd))
        self.stats.decode_errors = self.decoder.stats.errors
        return out

    def _send(self, msg: Message) -> bool:
        bus = self._bus
        if bus is None:
            return False
        ok = True
        for f in self.codec.encode(msg):
            _, corrupted = self._corrupt(f.data)
            if corrupted:  # destroyed by the bus CRC: never delivered
                self.stats.corrupted += 1
                ok = False
                continue
            bus.send(
                can.Message(
                    arbitration_id=f.arbitration_id,
                    data=f.data,
                    is_extended_id=False,
                    is_fd=f.is_fd,
                    bitrate_switch=f.is_fd,
                )
            )
        return ok

    def _close_transport(self) -> None:
        with self._bus_lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()
