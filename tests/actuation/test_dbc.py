"""The DBC says what the code does: cycle times, the segment multiplexor, value tables."""

from __future__ import annotations

from importlib import resources

import cantools
import pytest

from continuum_wrench.actuation.backend import BackendConfig
from continuum_wrench.actuation.can_codec import DBC_RESOURCE, CanCodec, CanDecoder
from continuum_wrench.actuation.link_budget import LinkRates
from continuum_wrench.actuation.messages import (
    CHANNELS_PER_SEGMENT,
    MAX_SEGMENTS,
    ActuatorState,
    ActuatorStatus,
    ChannelStatus,
    Command,
    DeviceFault,
    DeviceState,
    FaultCode,
    LoadCellSample,
)
from continuum_wrench.sim_backend.devices.model import DeviceConfig

N_CH = CHANNELS_PER_SEGMENT * MAX_SEGMENTS


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    # loaded afresh and strict (overlapping signals, lengths), not through the codec's cache
    text = resources.files("continuum_wrench.actuation").joinpath(DBC_RESOURCE).read_text()
    return cantools.database.load_string(text, database_format="dbc", strict=True)


def _ms(period_s: float) -> int:
    return round(period_s * 1000)


def test_cycle_times_are_the_default_rates(db):
    rates, dev, cfg = LinkRates(), DeviceConfig(), BackendConfig()
    period = dev.sample_period_s
    expected = {
        "LC_SAMPLE": _ms(1 / rates.sample_rate_hz),
        "ACT_SETPOINT": _ms(1 / rates.setpoint_rate_hz),
        "ACT_FEEDBACK": _ms(1 / rates.feedback_rate_hz),
        "ACT_STATUS": _ms(1 / rates.status_rate_hz),
        "HOST_HEARTBEAT": _ms(cfg.host_heartbeat_period_s),
        "DEVICE_HEARTBEAT": _ms(1 / rates.heartbeat_rate_hz),
        "DEVICE_INFO": _ms(dev.info_every * period),
    }
    # the simulated board sends at the rates the host budgets for
    assert _ms(period) == expected["LC_SAMPLE"]
    assert _ms(dev.feedback_every * period) == expected["ACT_FEEDBACK"]
    assert _ms(dev.status_every * period) == expected["ACT_STATUS"]
    assert _ms(dev.heartbeat_every * period) == expected["DEVICE_HEARTBEAT"]
    got = {m.name: m.cycle_time for m in db.messages if m.cycle_time}
    assert got == expected
    send = {m.name: m.send_type for m in db.messages}
    assert send == {
        "LC_SAMPLE": "Cyclic",
        "ACT_SETPOINT": "CyclicIfActive",  # while a move or teleoperation streams
        "ACT_FEEDBACK": "Cyclic",
        "ACT_STATUS": "Cyclic",
        "HOST_HEARTBEAT": "Cyclic",
        "DEVICE_HEARTBEAT": "CyclicAndSpontaneous",  # and on a state change
        "DEVICE_INFO": "Cyclic",
        "DEVICE_FAULT": "Spontaneous",
        "HOST_COMMAND": "Spontaneous",
        "SIM_CLOCK": "Spontaneous",
    }


PER_SEGMENT = {
    "LC_SAMPLE": ("status", "counts"),
    "ACT_SETPOINT": ("position",),
    "ACT_FEEDBACK": ("position",),
    "ACT_STATUS": ("state", "fault"),
}


@pytest.mark.parametrize("name", sorted(PER_SEGMENT))
def test_per_segment_messages_declare_the_segment_multiplexor(db, name):
    m = db.get_message_by_name(name)
    assert m.is_multiplexed()
    (mux,) = [sg for sg in m.signals if sg.is_multiplexer]
    assert (mux.name, mux.start, mux.length) == ("segment", 0, 4)
    plain = {sg.name for sg in m.signals if sg.multiplexer_ids is None}
    assert plain == ({"segment", "seq"} if name == "LC_SAMPLE" else {"segment"})
    for sg in m.signals:
        if sg.multiplexer_ids is None:
            continue
        prefix, k = sg.name.rsplit("_", 1)
        assert prefix in PER_SEGMENT[name]
        assert sg.multiplexer_ids == [int(k) // CHANNELS_PER_SEGMENT]
        assert sg.multiplexer_signal == "segment"
    names = {sg.name for sg in m.signals}
    assert names == plain | {f"{p}_{k}" for p in PER_SEGMENT[name] for k in range(N_CH)}


def test_the_other_messages_are_not_multiplexed(db):
    others = {m.name for m in db.messages if not m.is_multiplexed()}
    assert others == {m.name for m in db.messages} - set(PER_SEGMENT)


def test_cantools_decodes_our_frames_by_channel(db):
    codec = CanCodec(3)
    sample = LoadCellSample(7, tuple(range(100, 109)), (0, 1, 2, 3, 0, 0, 0, 0, 1))
    decoded: dict[str, object] = {}
    for f in codec.encode(sample):
        decoded.update(db.decode_message(f.arbitration_id, f.data))
    assert [decoded[f"counts_{k}"] for k in range(9)] == list(sample.counts)
    assert decoded["status_3"] == "ADC_FAULT" and decoded["status_8"] == "SATURATED_LOW"
    assert decoded["seq"] == 7
    status = ActuatorStatus((0, 1, 2) * 3, (0, 0, 1, 0, 0, 3, 0, 0, 4))
    decoded = {}
    for f in codec.encode(status):
        decoded.update(db.decode_message(f.arbitration_id, f.data))
    assert decoded["state_5"] == "FAULT" and decoded["fault_5"] == "DRIVER"
    assert decoded["fault_8"] == "POSITION_LIMIT"
    # and cantools' frames (encoded from choice names) are ours
    msg = db.get_message_by_name("ACT_STATUS")
    frames = [
        msg.encode(
            {"segment": s}
            | {f"state_{k}": status.states[k].name for k in range(3 * s, 3 * s + 3)}
            | {f"fault_{k}": status.faults[k].name for k in range(3 * s, 3 * s + 3)}
        )
        for s in range(3)
    ]
    assert frames == [f.data for f in codec.encode(status)]
    dec = CanDecoder(codec)
    assert [m for f in codec.encode(status) for m in dec.feed(f)] == [status]


def _choices(sg) -> dict[int, str]:
    return {int(v): str(n) for v, n in (sg.choices or {}).items()}


def test_value_tables_are_the_code_enums(db):
    faults = {int(e): e.name for e in FaultCode}
    states = {int(e): e.name for e in ActuatorState}
    # the board sends bits 0-1; STUCK (bit 2) is the host's
    wire_status = {int(e): n for n, e in ChannelStatus.__members__.items() if int(e) < 4}
    expected = {
        ("DEVICE_FAULT", "fault"): faults,
        ("DEVICE_FAULT", "actuator"): {DeviceFault(FaultCode.DRIVER).actuator: "BOARD"},
        ("HOST_COMMAND", "command"): {int(e): e.name for e in Command},
        ("DEVICE_HEARTBEAT", "state"): {int(e): e.name for e in DeviceState},
        ("DEVICE_HEARTBEAT", "fault"): faults,
    }
    for k in range(N_CH):
        expected["LC_SAMPLE", f"status_{k}"] = wire_status
        expected["ACT_STATUS", f"state_{k}"] = states
        expected["ACT_STATUS", f"fault_{k}"] = faults
    got = {(m.name, sg.name): _choices(sg) for m in db.messages for sg in m.signals if sg.choices}
    assert got == expected
    # every state and fault signal has one, and its range is the enum's
    for m in db.messages:
        for sg in m.signals:
            if sg.name.split("_")[0] in ("state", "fault", "status", "command"):
                assert (m.name, sg.name) in expected
                table = expected[m.name, sg.name]
                assert (sg.minimum, sg.maximum) == (min(table), max(table))
