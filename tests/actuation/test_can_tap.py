"""The CAN backend's frame tap: every frame, both directions, with the bus's own stamps."""

from __future__ import annotations

import asyncio
import time
import uuid

import can
import numpy as np
from tests.waiting import async_wait_until

from continuum_wrench.actuation.can_backend import CanBackend
from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame, load_dbc
from continuum_wrench.actuation.can_record import RX_TOPIC, TX_TOPIC, CanFrameRecord
from continuum_wrench.actuation.messages import LoadCellSample
from continuum_wrench.actuation.registry import open_backend

ID = {m.name: m.frame_id for m in load_dbc().messages}
ID_ACT_SETPOINT, ID_HOST_COMMAND = ID["ACT_SETPOINT"], ID["HOST_COMMAND"]
ID_HOST_HEARTBEAT, ID_SIM_CLOCK, ID_LC_SAMPLE = (
    ID["HOST_HEARTBEAT"],
    ID["SIM_CLOCK"],
    ID["LC_SAMPLE"],
)
HOST_IDS = {ID_HOST_COMMAND, ID_ACT_SETPOINT, ID_HOST_HEARTBEAT, ID_SIM_CLOCK}


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


def _key(r: CanFrameRecord | can.Message) -> tuple[int, bytes]:
    if isinstance(r, CanFrameRecord):
        return r.arbitration_id, r.data
    return r.arbitration_id, bytes(r.data)


def _samples_of(records: list[CanFrameRecord]) -> dict[int, LoadCellSample]:
    dec = CanDecoder(CanCodec(3))
    out = {}
    for r in records:
        for m in dec.feed(CanFrame(r.arbitration_id, r.data)):
            if isinstance(m, LoadCellSample):
                out[m.seq] = m
    return out


def test_tap_sees_both_directions_on_a_virtual_bus_with_the_simulated_board():
    records: list[CanFrameRecord] = []

    async def body():
        b = open_backend("sim://?process=0")
        assert isinstance(b, CanBackend)
        b.tap_frames(records.append)
        # a third node on the same python-can virtual channel hears the host and the board
        listener = can.Bus(interface="virtual", channel=b.channel)
        t_open = time.time_ns()
        try:
            async with b:
                await b.enable()
                assert await b.write_setpoints(np.zeros(9))
                samples = [await b.read_sample() for _ in range(30)]
                b.tap_frames(None)
                n_tapped = len(records)
                await b.read_sample()
                assert len(records) == n_tapped  # the tap is off
            heard = _drain(listener)
        finally:
            listener.shutdown()
        return b, samples, heard, t_open, time.time_ns()

    b, samples, heard, t_open, t_close = asyncio.run(body())
    rx = [r for r in records if r.direction == "rx"]
    tx = [r for r in records if r.direction == "tx"]
    assert {r.topic for r in rx} == {RX_TOPIC} and {r.topic for r in tx} == {TX_TOPIC}
    host = [m for m in heard if m.arbitration_id in HOST_IDS]
    board = [m for m in heard if m.arbitration_id not in HOST_IDS]
    # every frame the host sent while tapped, in order, with its bytes
    assert [_key(r) for r in tx] == [_key(m) for m in host[: len(tx)]]
    assert (ID_HOST_COMMAND, b"\x01") in [_key(r) for r in tx]  # ENABLE
    setpoint = [r for r in tx if r.arbitration_id == ID_ACT_SETPOINT]
    assert [r.data[0] & 0xF for r in setpoint] == [0, 1, 2]  # one frame per segment
    # a sent frame is stamped when it was handed to the bus: before the bus's own stamp
    for r, m in zip(tx, host, strict=False):
        assert t_open <= r.timestamp_ns <= round(m.timestamp * 1e9) + 1000
    # every frame the board sent, in order, with the bus's stamp (python-can's)
    assert [(*_key(r), r.timestamp_ns) for r in rx] == [
        (*_key(m), round(m.timestamp * 1e9)) for m in board[: len(rx)]
    ]
    assert all(t_open <= r.timestamp_ns <= t_close for r in records)
    for r in records:
        assert not (r.is_extended or r.is_error or r.is_remote or r.is_fd)
        assert r.dlc == len(r.data) and r.bus == b.url
    # the samples the host read are the sample frames the tap saw
    seen = _samples_of(rx)
    for s in samples:
        assert tuple(s.counts.tolist()) == seen[s.seq].counts
    assert sum(r.arbitration_id == ID_LC_SAMPLE for r in rx) >= 3 * len(samples)


def test_tap_on_the_board_process_socket_pair():
    records: list[CanFrameRecord] = []

    async def body():
        b = open_backend("sim://")
        b.tap_frames(records.append)
        t_open = time.time_ns()
        async with b:
            samples = [await b.read_sample() for _ in range(20)]
        return samples, t_open, time.time_ns()

    samples, t_open, t_close = asyncio.run(body())
    rx = [r for r in records if r.direction == "rx"]
    stamps = [r.timestamp_ns for r in rx]
    assert stamps == sorted(stamps) and t_open <= stamps[0] and stamps[-1] <= t_close
    seen = _samples_of(rx)
    for s in samples:
        assert tuple(s.counts.tolist()) == seen[s.seq].counts
    assert any(r.direction == "tx" and r.arbitration_id == ID_SIM_CLOCK for r in records)


def test_on_frame_passes_error_remote_and_foreign_frames_and_their_flags():
    channel = f"tap-{uuid.uuid4().hex[:8]}"
    records: list[CanFrameRecord] = []

    async def body():
        peer = can.Bus(interface="virtual", channel=channel)

        async def device():
            k = 0
            while True:
                _drain(peer)
                peer.send(
                    can.Message(arbitration_id=0x701, data=[k % 256, 0, 0], is_extended_id=False)
                )
                k += 1
                await asyncio.sleep(0.002)  # pacing: the device's heartbeat period

        task = asyncio.create_task(device())
        b = CanBackend("virtual", channel, on_frame=records.append)
        try:
            async with b:
                odd = [
                    can.Message(arbitration_id=0x1ABCDE0, data=b"\x09", is_extended_id=True),
                    can.Message(
                        arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False
                    ),
                    can.Message(
                        arbitration_id=0x4, is_error_frame=True, dlc=0, is_extended_id=False
                    ),
                ]
                for m in odd:
                    peer.send(m)
                await async_wait_until(
                    lambda: sum(r.arbitration_id in (0x1ABCDE0, 0x123, 0x4) for r in records) == 3,
                    "the tap to see the three odd frames",
                )
                foreign = b.decoder.stats.foreign
        finally:
            task.cancel()
            peer.shutdown()
        return foreign

    foreign = asyncio.run(body())
    assert foreign >= 3  # the backend still ignores them; the tap keeps them
    by_id = {r.arbitration_id: r for r in records if r.direction == "rx"}
    ext, rtr, err = by_id[0x1ABCDE0], by_id[0x123], by_id[0x4]
    assert (ext.is_extended, ext.is_remote, ext.is_error, ext.dlc, ext.data) == (
        True,
        False,
        False,
        1,
        b"\x09",
    )
    assert (rtr.is_remote, rtr.dlc, rtr.data, rtr.is_extended) == (True, 4, b"", False)
    assert err.is_error and not err.is_remote
    assert {r.bus for r in records} == {f"can://virtual/{channel}"}
    assert any(r.direction == "tx" and r.arbitration_id == ID_HOST_HEARTBEAT for r in records)
