"""Driver transcripts: the real CanBackend / SerialBackend against a scripted peer.

The peer is this test (no emulator): it sends heartbeats, answers ENABLE, and records
exactly what the driver put on the wire.
"""

from __future__ import annotations

import asyncio
import os
import tty
import uuid

import can
import numpy as np
from tests.waiting import async_wait_until

from continuum_wrench.actuation.backend import BackendConfig
from continuum_wrench.actuation.can_backend import CanBackend
from continuum_wrench.actuation.limits import CommandLimits
from continuum_wrench.actuation.messages import DeviceHeartbeat, LoadCellSample
from continuum_wrench.actuation.serial_backend import SerialBackend
from continuum_wrench.actuation.serial_codec import SerialDeframer, encode_frame

# 1 count = pitch / counts_per_rev = 0.5 mm / 4096; these positions are whole counts.
COUNTS = (0, 1, -1, 1000, -1000, 4096, -4096, 12345, -12345)
POSITIONS_M = np.array(COUNTS) * 0.5e-3 / 4096
# segment 1 by hand: 1 | 1000 << 4 -> 81 3e 00; -1000 (0xffc18) from bit 24 -> 18 fc, low
# nibble f; 4096 from bit 44 -> high nibble 0, then 0x100 -> 00 01.
SETPOINT_FRAMES = [
    (0x200, "0000000100f0ffff"),
    (0x200, "813e0018fc0f0001"),
    (0x200, "0200ff393070fcfc"),
]
SETPOINT_BYTES = bytes.fromhex(
    "040225090101010201010107ffffffffe803010518fcffff0210010106f0ffff39300107c7cfffff8ce800"
)
SAMPLE = LoadCellSample(9, (2048,) * 9, (0,) * 9)
# Wide limits: a transcript is about bytes, not about the motion limits.
CONFIG = BackendConfig(limits=CommandLimits.symmetric(9, 0.01, 1e3, 1e9))


def test_can_backend_transcript():
    channel = f"t-{uuid.uuid4().hex[:8]}"

    async def body():
        peer = can.Bus(interface="virtual", channel=channel)
        state = {"s": 0}
        seen: list[can.Message] = []

        async def device():
            k = 0
            while True:
                while (m := peer.recv(0)) is not None:
                    seen.append(m)
                    if m.arbitration_id == 0x0A0 and m.data[0] == 1:
                        state["s"] = 1
                peer.send(
                    can.Message(
                        arbitration_id=0x701, data=[k % 256, state["s"], 0], is_extended_id=False
                    )
                )
                k += 1
                await asyncio.sleep(0.002)  # pacing: the device's heartbeat period

        task = asyncio.create_task(device())
        b = CanBackend("virtual", channel, config=CONFIG)
        try:
            async with b:
                await b.enable()
                assert await b.write_setpoints(POSITIONS_M)
                await async_wait_until(
                    lambda: sum(m.arbitration_id == 0x200 for m in seen) >= len(SETPOINT_FRAMES),
                    "the device to receive the setpoint frames",
                )
                # and the other way: documented sample frames -> the documented values
                # seq 9 << 10 -> byte 1 = 0x24; 2048 at bits 26, 38, 50 -> 0x20, 0x02, 0x20
                for d in ("0024000020000220", "0124000020000220", "0224000020000220"):
                    peer.send(
                        can.Message(
                            arbitration_id=0x100, data=bytes.fromhex(d), is_extended_id=False
                        )
                    )
                s = await b.read_sample()
        finally:
            task.cancel()
            peer.shutdown()
        return seen, s

    seen, s = asyncio.run(body())
    sp = [(m.arbitration_id, bytes(m.data).hex()) for m in seen if m.arbitration_id == 0x200]
    assert sp == SETPOINT_FRAMES
    commands = [bytes(m.data).hex() for m in seen if m.arbitration_id == 0x0A0]
    assert commands in (["01"], ["01", "02"])  # ENABLE; close() sends DISABLE when enabled
    assert any(m.arbitration_id == 0x700 for m in seen)  # host heartbeats
    assert s.seq == SAMPLE.seq and tuple(s.counts.tolist()) == SAMPLE.counts
    np.testing.assert_allclose(s.forces_n, 0.0)


def test_serial_backend_transcript():
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)

    async def body():
        state = {"s": 0}
        received = bytearray()
        deframer = SerialDeframer(synced=True)

        async def device():
            k = 0
            while True:
                try:
                    data = os.read(master, 4096)
                except BlockingIOError:
                    data = b""
                received.extend(data)
                for m in deframer.feed(data):
                    if getattr(m, "command", None) == 1:
                        state["s"] = 1
                os.write(master, encode_frame(DeviceHeartbeat(k % 256, state["s"], 0)))
                k += 1
                await asyncio.sleep(0.002)  # pacing: the device's heartbeat period

        task = asyncio.create_task(device())
        b = SerialBackend(path, baud=1_000_000, config=CONFIG)
        try:
            async with b:
                await b.enable()
                assert await b.write_setpoints(POSITIONS_M)
                await async_wait_until(
                    lambda: SETPOINT_BYTES in received, "the device to receive the setpoints"
                )
                os.write(
                    master,
                    bytes.fromhex(
                        "04011e0902090208020802080208020802080208020802080101010101010101039dd500"
                    ),
                )
                s = await b.read_sample()
        finally:
            task.cancel()
        return bytes(received), s

    try:
        received, s = asyncio.run(body())
    finally:
        os.close(master)
        os.close(slave)
    assert SETPOINT_BYTES in received
    assert bytes.fromhex("06100101acef00") in received  # ENABLE
    assert s.seq == 9 and tuple(s.counts.tolist()) == SAMPLE.counts
