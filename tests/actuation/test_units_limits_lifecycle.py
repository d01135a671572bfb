"""Unit conversion, command limits, link budget and the lifecycle table."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.lifecycle import (
    TRANSITIONS,
    Event,
    LifecycleState,
    allowed_events,
    next_state,
)
from continuum_wrench.actuation.limits import CommandLimits, MotionState, check_setpoints
from continuum_wrench.actuation.link_budget import (
    LinkRates,
    can_budget,
    can_frame_bits,
    check_budget,
    serial_budget,
    serial_frame_bytes,
)
from continuum_wrench.actuation.messages import LoadCellSample
from continuum_wrench.actuation.serial_codec import encode_frame
from continuum_wrench.actuation.units import Calibration, EncoderScale, LoadCellCalibration
from continuum_wrench.errors import (
    BackendStateError,
    CommandError,
    LinkBudgetError,
    NonFiniteError,
    OutOfRangeError,
    UnknownKeyError,
)

S, E = LifecycleState, Event

EXPECTED = {
    (S.CLOSED, E.OPEN): S.CONNECTED,
    (S.CONNECTED, E.CLOSE): S.CLOSED,
    (S.CONNECTED, E.ENABLE): S.ENABLED,
    (S.CONNECTED, E.DISABLE): S.CONNECTED,
    (S.CONNECTED, E.FAULT): S.FAULT,
    (S.CONNECTED, E.RESET): S.CONNECTED,
    (S.ENABLED, E.CLOSE): S.CLOSED,
    (S.ENABLED, E.ENABLE): S.ENABLED,
    (S.ENABLED, E.DISABLE): S.CONNECTED,
    (S.ENABLED, E.FAULT): S.FAULT,
    (S.FAULT, E.CLOSE): S.CLOSED,
    (S.FAULT, E.DISABLE): S.FAULT,
    (S.FAULT, E.FAULT): S.FAULT,
    (S.FAULT, E.RESET): S.CONNECTED,
}


@pytest.mark.parametrize(("state", "event"), list(itertools.product(S, E)))
def test_next_state_exhaustive(state, event):
    if (state, event) in EXPECTED:
        assert next_state(state, event) is EXPECTED[(state, event)]
    else:
        with pytest.raises(BackendStateError):
            next_state(state, event)


def test_table_properties():
    assert dict(TRANSITIONS) == EXPECTED
    # A fault can never lead straight to ENABLED: only RESET leaves FAULT, to CONNECTED.
    assert {t for (s, _), t in TRANSITIONS.items() if s is S.FAULT} == {
        S.FAULT,
        S.CONNECTED,
        S.CLOSED,
    }
    assert allowed_events(S.CLOSED) == {E.OPEN}


def test_encoder_roundtrip_and_scale():
    enc = EncoderScale(n_channels=3, pitch_m=1e-3, gear_ratio=2.0, counts_per_rev=1000)
    assert enc.counts_per_m == pytest.approx(2e6)
    assert enc.to_counts([0.001, -0.0005, 0.0]) == (2000, -1000, 0)
    np.testing.assert_allclose(enc.to_m([2000, -1000, 0]), [0.001, -0.0005, 0.0])
    with pytest.raises(NonFiniteError):
        enc.to_counts([math.nan, 0, 0])
    with pytest.raises(OutOfRangeError):
        enc.to_counts([1.0, 0, 0])  # 2e6 counts > 20-bit range


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-0.05, 0.05), min_size=9, max_size=9))
def test_encoder_quantisation_bound(xs):
    enc = EncoderScale()
    back = enc.to_m(enc.to_counts(xs))
    assert np.max(np.abs(back - np.array(xs))) <= 0.5 / enc.counts_per_m + 1e-15


def test_load_cell_conversion_and_tare():
    cal = LoadCellCalibration(
        n_channels=3, gain_n_per_count=(0.01, 0.02, -0.01), offset_counts=(2000, 2048, 100)
    )
    np.testing.assert_allclose(cal.to_n([2000, 2148, 200]), [0.0, 2.0, -1.0])
    np.testing.assert_allclose(cal.to_n(cal.to_counts([0.3, -0.2, 1.0])), [0.3, -0.2, 1.0])
    t = cal.tared([2010, 2048, 100])
    np.testing.assert_allclose(t.to_n([2010, 2048, 100]), 0.0, atol=1e-12)
    lo, hi = LoadCellCalibration().range_n
    assert lo[0] == pytest.approx(-10.24) and hi[0] == pytest.approx(10.235)


def test_calibration_toml(tmp_path):
    p = tmp_path / "cal.toml"
    p.write_text(
        "[encoder]\npitch_m = 1e-3\ncounts_per_rev = 2000\n"
        "[load_cells]\ngain_n_per_count = 0.004\n"
        "offset_counts = [2040, 2041, 2042, 2043, 2044, 2045, 2046, 2047, 2048]\n"
    )
    cal = Calibration.from_toml(p)
    assert cal.encoder.counts_per_m == pytest.approx(2e6)
    assert cal.load_cells.offset_counts[8] == 2048
    p.write_text("[load_cells]\ngain_n_per_cnt = 1\n")
    with pytest.raises(UnknownKeyError, match="gain_n_per_cnt"):
        Calibration.from_toml(p)


LIM = CommandLimits.symmetric(3, stroke_m=0.01, velocity_max_m_s=0.02, acceleration_max_m_s2=2.0)


def test_limits_accept_and_reject():
    s0 = check_setpoints(LIM, [0.0, 0.0, 0.0])
    assert s0.velocities_m_s == (0.0, 0.0, 0.0)
    s1 = check_setpoints(LIM, [1e-6, 0.0, -1e-6], s0, 1e-3)  # 1 mm/s, 1 m/s^2
    assert s1.velocities_m_s[0] == pytest.approx(1e-3)
    for bad in ([math.nan, 0, 0], [0, math.inf, 0]):
        with pytest.raises(CommandError, match="non-finite"):
            check_setpoints(LIM, bad)
    with pytest.raises(CommandError, match="actuator 2"):
        check_setpoints(LIM, [0, 0, 0.011])
    with pytest.raises(CommandError, match="velocity"):
        check_setpoints(LIM, [4e-5, 0, 0], MotionState((1e-5, 0, 0), (0.02, 0, 0)), 1e-3)
    with pytest.raises(CommandError, match="acceleration"):
        check_setpoints(LIM, [1e-5, 0, 0], s0, 1e-3)  # 10 mm/s in one ms: 10 m/s^2
    with pytest.raises(CommandError):
        check_setpoints(LIM, [0, 0])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=3, max_size=3))
def test_limits_never_accept_out_of_window(xs):
    try:
        out = check_setpoints(LIM, xs)
    except CommandError:
        return
    assert all(math.isfinite(x) and abs(x) <= 0.01 for x in out.positions_m)


def test_frame_bits_known_values():
    assert can_frame_bits(8) == (135, 0)
    assert can_frame_bits(0) == (34 + 8 + 13, 0)
    nominal, data = can_frame_bits(64, fd=True)
    assert nominal == 34
    assert data > 8 * 64


def test_serial_frame_bytes_matches_encoder():
    sample = LoadCellSample(0, (1,) * 9, (0,) * 9)
    assert len(encode_frame(sample)) <= serial_frame_bytes(30)
    assert serial_frame_bytes(30) == 36


def test_budget_refusal_states_the_figure():
    rates = LinkRates(setpoint_rate_hz=1000, feedback_rate_hz=1000)
    budget = can_budget(rates)
    assert budget.load == pytest.approx(1.262, abs=1e-3)
    with pytest.raises(LinkBudgetError, match=r"126\.2%"):
        check_budget(budget)
    assert check_budget(can_budget(LinkRates())).load == pytest.approx(0.654, abs=1e-3)
    assert check_budget(can_budget(rates, fd=True, data_bitrate=5e6)).load < 0.7
    with pytest.raises(LinkBudgetError, match="serial"):
        check_budget(serial_budget(LinkRates(), baud=115200))
    b = serial_budget(LinkRates(setpoint_rate_hz=1000), baud=1e6)
    assert b.load == pytest.approx(0.5015)  # device -> host: 36 + 10.75 + 2.5 + 0.9 %
    assert b.per_stream["ACTUATOR_SETPOINTS"] == pytest.approx(0.43)
