"""The decoder's load-cell fast path and the socket pair's raw receive give what the
general paths give: the same messages, counters and errors, the same frames and stamps."""

from __future__ import annotations

import asyncio
import contextlib
import select

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.can_codec import CanCodec, CanDecoder, CanFrame
from continuum_wrench.actuation.messages import (
    ActuatorFeedback,
    DeviceHeartbeat,
    LoadCellSample,
)
from continuum_wrench.actuation.socketpair_bus import (
    CAN_FRAME,
    CANFD_FRAME,
    INTERFACE,
    socket_pair,
)

#: LC_SAMPLE's frame id in the DBC (before the node offset)
LC_SAMPLE_ID = 0x100


def _stats(dec: CanDecoder) -> tuple:
    s = dec.stats
    return (s.frames, s.messages, s.foreign, s.errors, s.incomplete)


def _frames_of(codec: CanCodec, draw) -> list[CanFrame]:
    """A stream of the board's frames with damage: frames dropped, repeated, swapped,
    payloads cut, bits flipped, segments out of range, foreign ids."""
    out: list[CanFrame] = []
    n = codec.n_channels
    for i in range(draw(st.integers(1, 12))):
        kind = draw(st.sampled_from(["lc", "lc", "lc", "fb", "hb", "junk"]))
        if kind == "lc":
            counts = tuple(draw(st.lists(st.integers(0, 4095), min_size=n, max_size=n)))
            status = tuple(draw(st.lists(st.integers(0, 3), min_size=n, max_size=n)))
            seq = draw(st.sampled_from([i, i + 1, 65535, 7]))
            out += codec.encode(LoadCellSample(seq, counts, status))
        elif kind == "fb":
            out += codec.encode(ActuatorFeedback((i,) * n))
        elif kind == "hb":
            out += codec.encode(DeviceHeartbeat(i % 256, 1, 0))
        else:
            cid = draw(st.sampled_from([LC_SAMPLE_ID + codec.id_offset, 0x123, 0x280, 0x701]))
            out.append(CanFrame(cid, draw(st.binary(max_size=8))))
    ops = draw(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 10**6)), max_size=6))
    for op, at in ops:
        if not out:
            break
        k = at % len(out)
        f = out[k]
        if op == 0:
            del out[k]
        elif op == 1:
            out.insert(k, f)
        elif op == 2 and k + 1 < len(out):
            out[k], out[k + 1] = out[k + 1], f
        elif op == 3:
            out[k] = CanFrame(f.arbitration_id, f.data[: at % 8])
        elif op == 4 and f.data:
            b = bytearray(f.data)
            b[at % len(b)] ^= 1 << (at % 8)
            out[k] = CanFrame(f.arbitration_id, bytes(b))
        else:
            b = bytearray(f.data or bytes(8))
            b[0] = (b[0] & 0xF0) | (at % 16)  # any segment, in range or not
            out[k] = CanFrame(f.arbitration_id, bytes(b))
    return out


@pytest.mark.parametrize("n_segments, offset", [(3, 0), (1, 0), (2, 0x10), (5, 0)])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_the_load_cell_fast_path_decodes_as_the_general_path(n_segments, offset, data):
    codec = CanCodec(n_segments, id_offset=offset)
    frames = _frames_of(codec, data.draw)
    fast, ref = CanDecoder(codec), CanDecoder(codec, fast_samples=False)
    for i, f in enumerate(frames):
        got = fast.feed(f) if i % 2 else fast.feed_frame(f.arbitration_id, f.data, f.is_fd)
        assert got == ref.feed(f)
        assert _stats(fast) == _stats(ref)
    assert (fast.last_error is None) == (ref.last_error is None)


def test_the_fast_path_counts_and_completes_as_documented():
    codec = CanCodec(3)
    a = LoadCellSample(10, tuple(range(9)), (0, 1, 2, 3, 0, 1, 2, 3, 0))
    b = LoadCellSample(11, (4095,) * 9, (3,) * 9)
    fa, fb = codec.encode(a), codec.encode(b)
    dec = CanDecoder(codec)
    out = [m for f in [fa[0], fa[1], fb[2], fb[0], fb[1]] for m in dec.feed(f)]
    assert out == [b]  # frames of a group in any order; a lost frame abandons a group
    assert dec.stats.incomplete == 1 and dec.stats.messages == 1 and dec.stats.frames == 5
    assert dec.feed_frame(0x100, fa[2].data[:7]) == [] and dec.stats.errors == 1


@pytest.fixture
def pair():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach(), fd=True)
    yield host, b
    host.shutdown()
    b.close()


def test_raw_receive_gives_the_frames_and_stamps_of_recv_waiting(pair):
    host, board = pair
    datagrams = [
        CAN_FRAME.pack(0x100, 8, bytes(range(8))),
        b"\x00" * 15,  # no frame: counted, skipped
        CAN_FRAME.pack(0x7FF | 0x40000000, 0, bytes(8)),  # remote
        CAN_FRAME.pack(0x1ABCDE | 0x80000000, 3, b"abc" + bytes(5)),  # extended
        CAN_FRAME.pack(0x0000F000, 1, bytes(8)),  # 11-bit id with high bits: malformed
        CANFD_FRAME.pack(0x280, 12, 0x05, bytes(range(64))),
        CAN_FRAME.pack(0x20000001, 8, bytes(8)),  # error frame
    ]
    for d in datagrams * 2:
        board.send(d)
    select.select([host.fileno()], [], [], 1.0)
    raw: list = []
    assert host.recv_raw_waiting(raw, 3) == 3
    assert host.recv_raw_waiting(raw, 100) == 7
    assert host.recv_raw_waiting(raw, 100) == 0  # nothing waits: at once
    assert host.malformed == 4
    for d in datagrams * 2:
        board.send(d)
    select.select([host.fileno()], [], [], 1.0)
    msgs: list[can.Message] = []
    host.recv_waiting(msgs, 100)
    assert len(msgs) == len(raw) == 10
    for (word, data, fd, stamp), m in zip(raw, msgs, strict=True):
        assert (word & 0x1FFFFFFF) == m.arbitration_id
        assert bool(word & 0x80000000) == m.is_extended_id
        assert bool(word & 0x40000000) == m.is_remote_frame
        assert bool(word & 0x20000000) == m.is_error_frame
        assert bytes(data) == bytes(m.data) and fd == m.is_fd
        assert stamp > 0 and abs(stamp * 1e-9 - m.timestamp) < 5.0  # the kernel's stamp
    stamps = [r[3] for r in raw]
    assert stamps == sorted(stamps)


@contextlib.asynccontextmanager
async def _opened_backend():
    """A CanBackend on one end of a socket pair, opened after the board's first heartbeat
    and info on the other end; yields (backend, board socket, codec), closes both."""
    from continuum_wrench.actuation.can_backend import CanBackend, can_message
    from continuum_wrench.actuation.messages import DeviceInfo
    from continuum_wrench.actuation.socketpair_bus import encode_frame

    host, board = socket_pair()
    codec = CanCodec(3)
    b = CanBackend(INTERFACE, str(host.detach()))
    for m in (DeviceHeartbeat(0, 1, 0), DeviceInfo(1, 1.0, 2048)):
        for f in codec.encode(m):
            board.send(encode_frame(can_message(f)))
    await b.open()
    try:
        yield b, board, codec
    finally:
        await b.close()
        board.close()


def test_a_sample_whose_frames_arrive_apart_is_assembled_once_whole():
    """The drain that finds a sample's group incomplete waits a bounded time for the rest;
    a frame that never comes leaves nothing queued, and the next whole sample is read."""
    from continuum_wrench.actuation.can_backend import can_message
    from continuum_wrench.actuation.socketpair_bus import encode_frame

    async def run() -> list[LoadCellSample]:
        async with _opened_backend() as (b, board, codec):
            got = []
            a = codec.encode(LoadCellSample(5, tuple(range(9)), (0,) * 9))
            c = codec.encode(LoadCellSample(7, (9,) * 9, (1,) * 9))
            for f in a[:2]:  # the third frame of seq 5 is lost
                board.send(encode_frame(can_message(f)))
            for _ in range(50):
                await asyncio.sleep(0.002)
                if b.decoder.stats.frames >= 4:  # heartbeat + info + two frames taken
                    break
            assert b.pending_samples == 0 and b.decoder.group_pending
            for f in c:
                board.send(encode_frame(can_message(f)))
            got.append(await b.read_sample(timeout_s=5.0))
            assert b.decoder.stats.incomplete == 1 and not b.decoder.group_pending
            return got

    (s,) = asyncio.run(run())
    assert s.seq == 7 and s.counts.tolist() == [9] * 9 and s.lost == 0


def test_a_bundle_split_by_the_drain_limit_is_read_without_another_datagram():
    """A drain stops at DRAIN_MAX_FRAMES; a bundle it split keeps its rest in the bus, where
    the descriptor does not show it: the backend reads it without waiting for the board's
    next datagram."""
    from continuum_wrench.actuation.can_backend import DRAIN_MAX_FRAMES, can_message
    from continuum_wrench.actuation.socketpair_bus import encode_frame

    async def run() -> list[int]:
        async with _opened_backend() as (b, board, codec):
            frames = []
            n = 86  # 258 sample frames and 8 heartbeats: past one drain's limit
            for k in range(n):
                msgs = [LoadCellSample(k, (k % 4000,) * 9, (0,) * 9)]
                if k % 10 == 9:  # the board's heartbeat, every 10 ms
                    msgs.append(DeviceHeartbeat(k // 10 % 256, 1, 0))
                for m in msgs:
                    frames += [encode_frame(can_message(f)) for f in codec.encode(m)]
            # bundles of 60 (as a board may send them): the drain's limit falls inside
            # the last one, so its rest waits in the bus with the socket empty
            assert len(frames) % 60 > DRAIN_MAX_FRAMES % 60
            for i in range(0, len(frames), 60):
                board.send(b"".join(frames[i : i + 60]))
            got = []
            for _ in range(n):  # no datagram follows: each must come from what was sent
                got.append((await b.read_sample(timeout_s=2.0)).seq)
            return got

    got = asyncio.run(run())
    assert got == list(range(len(got)))
