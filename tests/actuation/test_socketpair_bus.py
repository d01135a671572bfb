"""The simulated rig's bus between processes: python-can over an AF_UNIX socket pair."""

from __future__ import annotations

import errno
import socket
import struct
import time

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.socketpair_bus import (
    CAN_EFF_FLAG,
    CAN_FRAME,
    CANFD_FRAME,
    FD_LENGTHS,
    INTERFACE,
    MAX_BUNDLE_FRAMES,
    SocketPairBus,
    decode_frame,
    encode_bundle,
    encode_frame,
    socket_pair,
    split_datagram,
)


@pytest.fixture
def pair():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach(), fd=True)
    board = can.Bus(interface=INTERFACE, channel=b.detach(), fd=True)
    yield host, board
    for bus in (host, board):
        bus.shutdown()


def test_it_is_a_python_can_interface_by_name(pair):
    host, _board = pair
    assert isinstance(host, SocketPairBus) and host.fileno() >= 0


def test_frames_cross_in_order_with_the_senders_kernel_stamp(pair):
    host, board = pair
    before = time.time()
    for i in range(100):
        board.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]) * 8, is_extended_id=False))
    got = [host.recv(1.0) for _ in range(100)]
    after = time.time()
    assert [m.arbitration_id for m in got] == [0x100 + i for i in range(100)]
    assert [bytes(m.data) for m in got] == [bytes([i]) * 8 for i in range(100)]
    stamps = [m.timestamp for m in got]
    assert stamps == sorted(stamps) and before <= stamps[0] and stamps[-1] <= after
    assert host.recv(0) is None  # nothing more, no echo of anyone's own frames
    assert board.recv(0) is None


def test_fd_frames_and_flags_round_trip(pair):
    host, board = pair
    sent = [
        can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02", is_extended_id=True),
        can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=0, is_extended_id=False),
        can.Message(
            arbitration_id=0x321,
            data=bytes(range(64)),
            is_fd=True,
            bitrate_switch=True,
            is_extended_id=False,
        ),
        can.Message(
            arbitration_id=0x42,
            data=bytes(12),
            is_fd=True,
            error_state_indicator=True,
            is_extended_id=False,
        ),
    ]
    for m in sent:
        host.send(m)
    for m in sent:
        r = board.recv(1.0)
        assert r is not None
        assert r.equals(m, timestamp_delta=None, check_channel=False, check_direction=False)


def test_an_fd_frame_on_a_classic_bus_and_impossible_lengths_are_refused():
    a, b = socket_pair()
    bus = can.Bus(interface=INTERFACE, channel=a.detach())
    try:
        with pytest.raises(can.CanOperationError, match="FD"):
            bus.send(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))
        with pytest.raises(can.CanOperationError, match="13 bytes"):
            encode_frame(can.Message(arbitration_id=1, data=bytes(13), is_fd=True, check=False))
    finally:
        bus.shutdown()
        b.close()


@pytest.mark.parametrize(
    "make",
    [
        lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM),
        lambda: socket.socket(socket.AF_INET, socket.SOCK_STREAM),
        lambda: socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)[0],
    ],
    ids=["udp", "tcp", "unix-dgram"],
)
def test_only_a_unix_seqpacket_socket_can_be_a_bus(make):
    sock = make()
    try:
        with pytest.raises(can.CanInitializationError, match="AF_UNIX SOCK_SEQPACKET"):
            can.Bus(interface=INTERFACE, channel=sock.fileno())
        assert sock.fileno() >= 0  # refused, not taken: the caller still owns it
    finally:
        sock.close()


def test_a_channel_that_is_no_descriptor_is_refused():
    with pytest.raises(can.CanInitializationError, match="file descriptor"):
        can.Bus(interface=INTERFACE, channel="239.255.1.1")


def test_a_closed_peer_ends_the_bus_both_ways():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    b.sendall(CAN_FRAME.pack(0x10, 1, b"\x05" + bytes(7)))  # queued before the close
    b.close()
    try:
        first = host.recv(1.0)
        assert first is not None and bytes(first.data) == b"\x05"  # nothing queued is lost
        with pytest.raises(can.CanOperationError) as rx:
            host.recv(1.0)
        assert rx.value.error_code == errno.EPIPE
        with pytest.raises(can.CanOperationError) as tx:
            host.send(can.Message(arbitration_id=1, data=b"", is_extended_id=False))
        assert tx.value.error_code in (errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN)
    finally:
        host.shutdown()


def test_a_peer_that_stops_reading_makes_send_time_out_not_block():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    try:
        msg = can.Message(arbitration_id=1, data=bytes(8), is_extended_id=False)
        sent = 0
        with pytest.raises(can.CanOperationError) as full:
            while sent < 1_000_000:
                host.send(msg, timeout=0)
                sent += 1
        assert full.value.error_code == errno.EAGAIN
        assert sent >= 1000  # buffers hold at least a second of the board's traffic
    finally:
        host.shutdown()
        b.close()


def test_datagrams_that_are_no_frames_are_counted_and_skipped():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    try:
        bad = [
            b"\x00" * 15,
            b"\x00" * 17,
            CAN_FRAME.pack(0x10, 9, bytes(8)),  # classic frame longer than 8
            CANFD_FRAME.pack(0x10, 13, 4, bytes(64)),  # no such FD length
            CAN_FRAME.pack(0x0000F000, 1, bytes(8)),  # 11-bit id with high bits set
        ]
        for raw in bad:
            b.send(raw)
        b.send(CAN_FRAME.pack(0x321, 2, b"\xab\xcd" + bytes(6)))
        got = host.recv(1.0)
        assert got is not None and got.arbitration_id == 0x321 and bytes(got.data) == b"\xab\xcd"
        assert host.malformed == len(bad)
    finally:
        host.shutdown()
        b.close()


def test_filters_apply_in_software(pair):
    host, board = pair
    host.set_filters([{"can_id": 0x200, "can_mask": 0x7F0}])
    for cid in (0x100, 0x205, 0x300, 0x20F):
        board.send(can.Message(arbitration_id=cid, data=b"", is_extended_id=False))
    assert [host.recv(0.5).arbitration_id for _ in range(2)] == [0x205, 0x20F]
    assert host.recv(0) is None


def test_the_pair_has_no_address_anyone_could_reach():
    a, b = socket_pair()
    try:
        # unnamed (no filesystem or abstract name): only the holders of the two ends reach it
        assert a.getsockname() in ("", b"") and a.getpeername() in ("", b"")
    finally:
        a.close()
        b.close()


@settings(max_examples=600, deadline=None, derandomize=True)
@given(st.binary(min_size=0, max_size=80))
def test_any_datagram_decodes_to_a_well_formed_frame_or_none(raw):
    msg = decode_frame(raw, 1.0)
    if msg is None:
        return
    assert len(raw) in (CAN_FRAME.size, CANFD_FRAME.size)
    assert len(msg.data) <= (64 if msg.is_fd else 8)
    assert not msg.is_fd or len(msg.data) in FD_LENGTHS
    assert msg.arbitration_id <= (0x1FFFFFFF if msg.is_extended_id else 0x7FF)
    # what decodes re-encodes to the same frame (up to padding and reserved bytes)
    again = decode_frame(encode_frame(msg), 1.0)
    assert again is not None and again.equals(msg, timestamp_delta=None, check_channel=False)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(
    cid=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    ext=st.booleans(),
    eid=st.integers(0, 0x1FFFFFFF),
)
def test_every_classic_frame_round_trips_through_the_bytes(cid, data, ext, eid):
    m = can.Message(
        arbitration_id=eid if ext else cid, data=data, is_extended_id=ext, timestamp=2.0
    )
    raw = encode_frame(m)
    assert len(raw) == CAN_FRAME.size
    assert struct.unpack_from("=I", raw)[0] & 0x1FFFFFFF == m.arbitration_id
    r = decode_frame(raw, 2.0)
    assert r is not None and r.equals(m, check_channel=False)


def _frame(k: int) -> can.Message:
    return can.Message(arbitration_id=0x100, data=bytes([k] * 8), is_extended_id=False)


def test_a_peer_that_closes_with_frames_unread_still_delivers_its_last_frames():
    """The kernel reports ECONNRESET once, ahead of what the peer sent last: read it all."""
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    board = can.Bus(interface=INTERFACE, channel=b.detach())
    try:
        host.send(_frame(0xAA))  # a host frame the board never reads
        for k in range(3):
            board.send(_frame(k))
        board.shutdown()
        got = []
        with pytest.raises(can.CanOperationError) as end:
            for _ in range(10):
                m = host.recv(timeout=1.0)
                if m is not None:
                    got.append(m.data[0])
        assert got == [0, 1, 2] and end.value.error_code == errno.EPIPE
    finally:
        host.shutdown()


def test_a_host_that_closes_with_frames_unread_is_a_closed_bus_to_the_board():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    board = can.Bus(interface=INTERFACE, channel=b.detach())
    try:
        board.send(_frame(1))  # unread when the host closes
        host.shutdown()
        with pytest.raises(can.CanOperationError) as end:
            board.recv(timeout=1.0)
        assert end.value.error_code == errno.EPIPE  # what the emulator takes for "host gone"
    finally:
        board.shutdown()


def _wait_readable(bus: SocketPairBus) -> None:
    import select

    select.select([bus.fileno()], [], [], 1.0)


def test_recv_waiting_takes_what_has_arrived_in_order_up_to_a_limit(pair):
    host, board = pair
    for i in range(10):
        board.send(can.Message(arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False))
    _wait_readable(host)
    got: list[can.Message] = []
    host.recv_waiting(got, 4)
    host.recv_waiting(got, 100)
    assert [m.arbitration_id for m in got] == [0x100 + i for i in range(10)]
    assert [bytes(m.data) for m in got] == [bytes([i]) for i in range(10)]
    more: list[can.Message] = []
    host.recv_waiting(more, 100)  # nothing waits: returns at once, empty
    assert more == []


def test_recv_waiting_applies_the_filters(pair):
    host, board = pair
    host.set_filters([{"can_id": 0x200, "can_mask": 0x7F0}])
    for cid in (0x100, 0x205, 0x300, 0x20F):
        board.send(can.Message(arbitration_id=cid, data=b"", is_extended_id=False))
    _wait_readable(host)
    got: list[can.Message] = []
    host.recv_waiting(got, 100)
    assert [m.arbitration_id for m in got] == [0x205, 0x20F]


def test_recv_waiting_keeps_the_frames_before_the_end_of_the_bus():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    board = can.Bus(interface=INTERFACE, channel=b.detach())
    try:
        host.send(_frame(0xAA))  # unread by the board: its close resets the host's end
        for k in range(3):
            board.send(_frame(k))
        board.shutdown()
        got: list[can.Message] = []
        with pytest.raises(can.CanOperationError) as end:
            for _ in range(3):
                host.recv_waiting(got, 100)
        assert [m.data[0] for m in got] == [0, 1, 2] and end.value.error_code == errno.EPIPE
    finally:
        host.shutdown()


def _fd(cid: int, n: int, **kw) -> can.Message:
    return can.Message(
        arbitration_id=cid, data=bytes([cid & 0xFF]) * n, is_fd=True, is_extended_id=False, **kw
    )


def test_a_bundle_crosses_in_one_datagram_and_is_handed_over_frame_by_frame(pair):
    host, board = pair
    sent = [_frame(1), _fd(0x201, 12, bitrate_switch=True), _frame(2), _fd(0x202, 64)]
    sent.append(can.Message(arbitration_id=0x1ABCDE, data=b"\x07", is_extended_id=True))
    board.send_bundle(sent)
    board.send(_frame(3))
    _wait_readable(host)
    first: list = []
    assert host.recv_raw_waiting(first, 2) == 2  # one read; the bundle's rest waits
    assert [f[0] & 0x7FF for f in first] == [0x100, 0x201] and first[1][2] is True
    rest = [host.recv(1.0) for _ in range(4)]
    assert all(m is not None for m in rest)
    for m, want in zip(rest, [*sent[2:], _frame(3)], strict=True):
        assert m.equals(want, timestamp_delta=None, check_channel=False, check_direction=False)
    # a bundle's frames share the stamp of its datagram (the send), in ns and in s
    assert first[0][3] == first[1][3]
    assert rest[0].timestamp == rest[1].timestamp == rest[2].timestamp
    assert abs(rest[0].timestamp * 1e9 - first[0][3]) < 1e3
    assert host.recv(0) is None and host.malformed == 0


def test_a_long_bundle_goes_as_several_datagrams_in_order(pair):
    host, board = pair
    sent = [_frame(k % 256) for k in range(3 * MAX_BUNDLE_FRAMES + 5)]
    board.send_bundle(sent)
    got = [host.recv(1.0) for _ in sent]
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in sent]
    assert host.recv(0) is None
    datagrams = encode_bundle([encode_frame(m) for m in sent])
    assert [len(d) // CAN_FRAME.size for d in datagrams] == [MAX_BUNDLE_FRAMES] * 3 + [5]


def test_a_bundle_on_a_classic_bus_refuses_fd_frames_before_sending_any():
    a, b = socket_pair()
    bus = can.Bus(interface=INTERFACE, channel=a.detach())
    try:
        with pytest.raises(can.CanOperationError, match="FD"):
            bus.send_bundle([_frame(1), _fd(0x10, 8)])
        b.setblocking(False)
        with pytest.raises(BlockingIOError):
            b.recv(100)  # not even the classic frame before it
    finally:
        bus.shutdown()
        b.close()


def test_datagrams_the_frames_do_not_tile_are_one_malformed_each_and_bad_frames_are_skipped():
    a, b = socket_pair()
    host = can.Bus(interface=INTERFACE, channel=a.detach())
    try:
        good = CAN_FRAME.pack(0x321, 2, b"\xab\xcd" + bytes(6))
        bad_len = CAN_FRAME.pack(0x10, 9, bytes(8))
        b.send(good + good[:15])  # a tail short of a frame: nothing of it is taken
        b.send(good + bytes(40))  # 56 bytes: no tiling
        b.send(bytes(MAX_BUNDLE_FRAMES * CANFD_FRAME.size + 16))  # longer than any bundle
        b.send(good + bad_len + good)  # tiles: the bad frame alone is skipped
        got = [host.recv(1.0) for _ in range(2)]
        assert [m.arbitration_id for m in got] == [0x321, 0x321]
        assert host.recv(0) is None
        assert host.malformed == 4
    finally:
        host.shutdown()
        b.close()


_frames_st = st.lists(
    st.tuples(st.booleans(), st.integers(0, 0x7FF), st.integers(0, 64), st.booleans()),
    min_size=1,
    max_size=2 * MAX_BUNDLE_FRAMES + 3,
)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(_frames_st)
def test_any_bundle_gives_back_its_frames_in_order(spec):
    sent = []
    for fd, cid, n, brs in spec:
        if fd:
            n = min(x for x in FD_LENGTHS if x >= n)
            sent.append(_fd(cid, n, bitrate_switch=brs))
        else:
            sent.append(
                can.Message(arbitration_id=cid, data=bytes(min(n, 8)), is_extended_id=False)
            )
    frames = []
    for d in encode_bundle([encode_frame(m) for m in sent]):
        got, bad = split_datagram(d)
        assert bad == 0
        frames += got
    assert [(f[0], f[1], f[3]) for f in frames] == [
        (m.arbitration_id, bytes(m.data), m.is_fd) for m in sent
    ]


@settings(max_examples=400, deadline=None, derandomize=True)
@given(st.binary(min_size=0, max_size=300))
def test_any_datagram_splits_into_well_formed_frames_or_counts_malformed(raw):
    frames, bad = split_datagram(raw)
    for can_id, data, _flags, fd in frames:
        assert len(data) <= (64 if fd else 8)
        assert not fd or len(data) in FD_LENGTHS
        assert can_id & CAN_EFF_FLAG or not can_id & 0x1FFFF800
    assert bad >= 0
    if raw:
        assert frames or bad  # a datagram is frames, or counted
