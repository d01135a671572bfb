"""The board's cheaper tick: its counts, its frames on the socket pair, its truth copies."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from continuum_wrench.actuation.can_backend import can_message
from continuum_wrench.actuation.can_codec import CanCodec
from continuum_wrench.actuation.messages import (
    ADC_MAX,
    ActuatorFeedback,
    ActuatorSetpoints,
    Command,
    DeviceCommand,
    HostHeartbeat,
)
from continuum_wrench.actuation.socketpair_bus import (
    CAN_FRAME,
    CANFD_FRAME,
    INTERFACE,
    MAX_BUNDLE_FRAMES,
    decode_frame,
    socket_pair,
)
from continuum_wrench.sim_backend.devices.board_process import (
    BoardProcess,
    TruthWriter,
    truth_layout,
    truth_size,
    truth_slot_size,
)
from continuum_wrench.sim_backend.devices.can_device import CanDeviceEmulator, wire_bytes
from continuum_wrench.sim_backend.devices.model import to_count
from continuum_wrench.sim_backend.scenario import build_model

#: ties (to even), the rails, past them, the non-finite
COUNT_EDGES = (-math.inf, -3.2, -0.5, -0.0, 0.0, 0.4, 0.5, 1.5, 2.5, 2047.5, 2048.5, 4094.5)
COUNT_EDGES += (4094.51, 4095.0, 4095.4, 5e9, math.inf, math.nan)


@pytest.mark.parametrize(
    "x",
    COUNT_EDGES,
)
def test_a_count_is_numpys_rint_clipped_to_12_bits(x):
    ref = np.clip(np.rint(np.nan_to_num(np.array([x]), nan=0.0)), 0, ADC_MAX).astype(np.int64)
    assert to_count(x) == int(ref[0])
    assert type(to_count(x)) is int


def _ticks(model, n, t0=0):
    """n ticks of a board with its host alive and a move under way; its messages."""
    out = []
    enc = model.config.encoder
    for k in range(t0, t0 + n):
        t = k * 1_000_000
        if k % 10 == 0:
            out += model.handle(HostHeartbeat(k // 10 % 256), t)
        if k == 20:
            out += model.handle(DeviceCommand(Command.ENABLE), t)
        if k > 20 and k % 4 == 0:
            out += model.handle(ActuatorSetpoints(enc.to_counts([1e-3 * k / n] * model.n)), t)
        out += model.tick(t)
    return out


@pytest.mark.parametrize("fd", [False, True])
def test_the_socket_pair_carries_the_buses_own_bytes(fd):
    """The board writes the frames itself, bundled at the tick's end: the same bytes the
    bus would send, in the same order, repeated messages from its store as well."""
    model = build_model(3)
    host, board = socket_pair()
    emu = CanDeviceEmulator(
        model, str(board.detach()), fd=fd, interface=INTERFACE, bus_kwargs={"fd": fd}
    )
    codec = CanCodec(3, fd=fd)
    host.setblocking(False)
    try:
        msgs = _ticks(model, 200)
        assert any(isinstance(m, ActuatorFeedback) for m in msgs)
        want = []
        for m in msgs:
            want += [(f.arbitration_id, f.data) for f in codec.encode(m)]
            emu._emit(m)
        with pytest.raises(BlockingIOError):
            host.recv(100)  # nothing before the tick's end
        emu._flush()  # the tick's end: the frames leave as bundles
        got, sizes = [], []
        width = CANFD_FRAME.size if fd else CAN_FRAME.size
        with pytest.raises(BlockingIOError):
            while True:
                bundle = host.recv(MAX_BUNDLE_FRAMES * CANFD_FRAME.size)
                assert len(bundle) % width == 0
                sizes.append(len(bundle) // width)
                for off in range(0, len(bundle), width):
                    raw = bundle[off : off + width]
                    assert raw == wire_bytes(decode_frame_of(raw, fd))
                    msg = decode_frame(raw, 0.0)
                    assert msg is not None and msg.is_fd == fd
                    got.append((msg.arbitration_id, bytes(msg.data)))
        assert got == want
        assert max(sizes) == MAX_BUNDLE_FRAMES and sum(sizes) == len(want)
        assert emu.stats.tx_overruns == 0
    finally:
        emu.stop()
        host.close()


def decode_frame_of(raw: bytes, fd: bool):
    """The CanFrame of a datagram (to check wire_bytes against the bus's encode_frame)."""
    from continuum_wrench.actuation.can_codec import CanFrame
    from continuum_wrench.actuation.socketpair_bus import encode_frame

    msg = decode_frame(raw, 0.0)
    assert msg is not None
    f = CanFrame(msg.arbitration_id, bytes(msg.data), msg.is_fd)
    assert encode_frame(can_message(f)) == raw
    return f


def test_a_host_that_closes_its_end_silences_the_board():
    model = build_model(3)
    host, board = socket_pair()
    emu = CanDeviceEmulator(model, str(board.detach()), interface=INTERFACE)
    host.close()
    msgs = model.tick(0)
    for m in msgs:
        emu._emit(m)
    emu._flush()  # the tick's end: its bundle finds the bus closed
    assert emu._bus is None and emu.stats.tx_overruns == len(msgs)
    emu.stop()


def test_the_truth_is_copied_when_the_plant_changes_it():
    model = build_model(3, scenario={"load": [{"kind": "weight", "mass_g": 25.0}]})
    n = 3
    buf = np.zeros(truth_size(n))
    write = TruthWriter(buf, model.plant, n)
    slot, layout = truth_slot_size(n), truth_layout(n)

    def newest():
        a, b = buf[:slot], buf[slot:]
        s = a if a[1] >= b[1] else b
        assert s[0] % 2 == 0  # consistent
        return {key: s[lo:hi].reshape(shape) for key, shape, lo, hi in layout}

    for k in range(300):
        t = k * 1_000_000
        if k % 10 == 0:
            model.handle(HostHeartbeat(k // 10), t)
        if k == 5:
            model.handle(DeviceCommand(Command.ENABLE), t)
        if k == 8:
            model.handle(ActuatorSetpoints(model.config.encoder.to_counts([2e-4] * 9)), t)
        model.tick(t)
        write(t)
        truth = model.plant.truth()
        got = newest()
        for key, value in truth.items():
            np.testing.assert_array_equal(got[key], np.reshape(value, got[key].shape))
    # a move re-solves (new truth each time), rest copies nothing: fewer copies than ticks
    assert 2 < write.generation < 300
    assert write.generation == model.plant.truth_version


def test_the_truth_read_is_the_same_mapping_until_a_newer_generation():
    """BoardProcess.truth against the TruthWriter's two slots (no process: the reader on the
    writer's buffer): the same read-only mapping while nothing newer is published, a new one
    after a write, and the slow path while a slot's sequence lock is odd."""
    model = build_model(3, scenario={"load": [{"kind": "weight", "mass_g": 25.0}]})
    n = 3
    buf = np.zeros(truth_size(n))
    write = TruthWriter(buf, model.plant, n)
    reader = BoardProcess("serial", n, {})
    reader._buf = buf  # the reader's view of the shared memory, as start() maps it
    assert reader.truth() is None  # nothing written yet

    def step(t):
        model.tick(t)
        write(t)

    model.handle(HostHeartbeat(0), 0)
    step(0)
    first = reader.truth()
    assert first is not None and reader.truth() is first  # at rest: the same mapping
    assert not first["wrench"].flags.writeable  # shared, so read-only
    np.testing.assert_array_equal(first["wrench"], model.plant.truth()["wrench"])
    model.handle(DeviceCommand(Command.ENABLE), 1_000_000)
    model.handle(ActuatorSetpoints(model.config.encoder.to_counts([2e-4] * 9)), 1_000_000)
    gen = write.generation
    t = 1_000_000
    while write.generation == gen:  # until the move re-solves
        t += 1_000_000
        model.handle(HostHeartbeat(t // 10_000_000), t)
        step(t)
    second = reader.truth()
    assert second is not first and reader.truth() is second
    np.testing.assert_array_equal(second["psi"], model.plant.truth()["psi"])
    assert not np.array_equal(second["psi"], first["psi"])
    base = (write.generation % 2) * truth_slot_size(n)  # the newest slot
    buf[base] += 1.0  # odd: the board is writing it
    during = reader.truth()  # the slow path: the other slot (the first truth), not the cache
    assert write.generation == gen + 1 and during is not second
    np.testing.assert_array_equal(during["psi"], first["psi"])
    buf[base] += 1.0  # written (even again), the same generation: a fresh read once
    assert reader.truth() is reader.truth()


def test_a_can_message_on_the_virtual_bus_is_still_sent_through_python_can():
    """In this process (python-can's virtual bus) the board has no socket of its own."""
    model = build_model(3)
    ch = f"t-{id(model)}"
    with can.Bus(interface="virtual", channel=ch) as host:
        emu = CanDeviceEmulator(model, ch)
        assert emu._sock is None
        for m in model.tick(0):
            emu._emit(m)
        assert host.recv(1.0) is not None
        emu.stop()
