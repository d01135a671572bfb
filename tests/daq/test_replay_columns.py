"""Replay over columns: the one wrench kernel gives the same bits in a block of one (the live
loop) and in blocks of many (replay), and a real run's recording replays through the column
path bit-exact, with the record path's summary and the same ``--out`` file contents."""

from __future__ import annotations

import math
import re
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.cli import main
from continuum_wrench.daq.pipeline import Estimator, wrench_block
from continuum_wrench.daq.replay import ReplayOptions, replay
from continuum_wrench.estimation import RobotModel
from continuum_wrench.logging import open_recording

MODEL = RobotModel.reference()
#: a few configurations (bent, nearly the same, straight) as actuator positions
PSI = (
    (math.pi / 2 - 0.3, 0.0, math.pi / 2 - 0.2, 1.5, math.pi / 2 - 0.1, 3.0),
    (math.pi / 2 - 0.3, 0.0, math.pi / 2 - 0.2, 1.5, math.pi / 2 - 0.1, 3.1),
    (math.pi / 2, 0.0, math.pi / 2, 0.0, math.pi / 2, 0.0),
    (math.pi / 2 - 0.6, 2.0, math.pi / 2 - 0.5, -1.0, math.pi / 2 - 0.4, 0.5),
)
POSITIONS = [MODEL.joint_values(np.array(p)) for p in PSI]


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 9),
    m=st.integers(1, 40),
    cuts=st.lists(st.integers(0, 40), max_size=6),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_kernel_gives_a_sample_the_same_bits_in_any_block(n, m, cuts, seed) -> None:
    rng = np.random.default_rng(seed)
    scale = 10.0 ** rng.integers(-6, 4, size=(m, 6, n))  # wide magnitudes: rounding matters
    w0 = rng.normal(size=(m, 6)) * 10.0 ** rng.integers(-3, 3, size=(m, 6))
    sens = rng.normal(size=(m, 6, n)) * scale
    tau = rng.normal(size=(m, n)) * 10.0 ** rng.integers(-3, 3, size=(m, n))
    sens_t = np.ascontiguousarray(sens.transpose(0, 2, 1))
    one_by_one = np.array([wrench_block(w0[k], sens_t[k], tau[k]) for k in range(m)])
    bounds = sorted({0, m, *(c for c in cuts if c < m)})
    blocks = np.concatenate(
        [wrench_block(w0[a:b], sens_t[a:b], tau[a:b]) for a, b in pairwise(bounds)]
    )
    assert one_by_one.tobytes() == blocks.tobytes()
    # the definition: W_0, then each column's product, added left to right
    by_hand = w0.copy()
    for j in range(n):
        by_hand = by_hand + sens[:, :, j] * tau[:, j, None]
    assert by_hand.tobytes() == blocks.tobytes()
    buffered = np.empty((n + 1, 6))  # the live estimator's buffer, W_0 in its first row
    for k in range(m):
        buffered[0] = w0[k]
        assert wrench_block(w0[k], sens_t[k], tau[k], buffered).tobytes() == blocks[k].tobytes()
    assert np.allclose(blocks, w0 + np.einsum("kij,kj->ki", sens, tau), rtol=1e-9, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    which=st.lists(st.integers(0, len(POSITIONS) - 1), min_size=1, max_size=60),
    cuts=st.lists(st.integers(0, 60), max_size=5),
    seed=st.integers(0, 2**32 - 1),
)
def test_estimate_block_is_the_per_sample_estimator_bit_for_bit(which, cuts, seed) -> None:
    q = np.array([POSITIONS[k] for k in which])
    rng = np.random.default_rng(seed)
    tau = rng.normal(2.0, 1.0, size=(len(q), 9)) * 10.0 ** rng.integers(-3, 3, size=(len(q), 9))
    live = Estimator(MODEL)
    per_sample = [live(q[k], tau[k]) for k in range(len(q))]
    chunked = Estimator(MODEL)  # a cold cache: what a replay starts with
    bounds = sorted({0, len(q), *(c for c in cuts if c < len(q))})
    force, torque, index, psi_of = [], [], [], []
    for a, b in pairwise(bounds):
        blk = chunked.estimate_block(q[a:b], tau[a:b])
        force.append(blk.force_n)
        torque.append(blk.torque_nm)
        psi_of += [blk.configs[i] for i in blk.config_index.tolist()]
        index.append(blk.config_index)
    force_b, torque_b = np.concatenate(force), np.concatenate(torque)
    for k, e in enumerate(per_sample):
        assert e.force_n.tobytes() == force_b[k].tobytes()
        assert e.torque_nm.tobytes() == torque_b[k].tobytes()
        psi, valid, cond, fb, mb, chi, ok = psi_of[k]
        assert psi.tobytes() == e.psi.tobytes()
        assert (valid, cond, fb, mb, chi, ok) == (
            e.valid,
            e.condition,
            e.force_bound_n,
            e.moment_bound_nm,
            e.chi,
            e.configuration_ok,
        )


def test_estimate_block_refuses_what_the_live_estimator_refuses() -> None:
    from continuum_wrench.errors import InputError

    q = np.array([POSITIONS[0]] * 3)
    tau = np.ones((3, 9))
    tau[1, 4] = np.nan
    with pytest.raises(InputError, match="finite"):
        Estimator(MODEL).estimate_block(q, tau)
    with pytest.raises(InputError):
        Estimator(MODEL).estimate_block(q, np.ones((3, 8)))


# --- a real run's recording, replayed through both paths --------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("runs")
    move = ["--psi-deg", "30,0,20,90,10,180", "--move-duration", "0.6"]
    out = {}
    for name, extra in (("move", [*move, "--duration", "1.5"]), ("tare", [*move, "--tare"])):
        p = d / f"{name}.mcap"
        args = ["run", "--backend", "sim://?clock=virtual", "--scenario", "demo", *extra]
        if name == "tare":
            args += ["--duration", "2.5"]
        assert main([*args, "--record", str(p)]) == 0
        out[name] = p
    return out


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open_recording(path) as r:
        return [(m.channel.topic, m.log_time_ns, m.data) for m in r.iter_raw()]


@pytest.mark.parametrize(("name", "block"), [("move", 8192), ("move", 97), ("tare", 8192)])
def test_a_run_replays_bit_exact_through_columns_as_through_records(
    runs: dict[str, Path], tmp_path: Path, name: str, block: int, monkeypatch
) -> None:
    from continuum_wrench.daq import replay as replay_module

    monkeypatch.setattr(replay_module, "BLOCK", block)  # estimated and written in blocks
    rec = runs[name]
    with open_recording(rec) as r:
        n = r.counts["/wrench/estimate"]
        if name == "tare":
            assert r.counts["/loadcell/tare"] == 1
        positions = {tuple(x.position) for _, _, x in r.iter(topics=["/backbone/state"])}
    assert len(positions) > 20  # the move: many configurations
    fast = replay(
        ReplayOptions(rec, out_path=tmp_path / "c.mcap", progress=False, truth_stats=True)
    )
    slow = replay(
        ReplayOptions(
            rec, out_path=tmp_path / "r.mcap", progress=False, truth_stats=True, by_record=True
        )
    )
    assert fast["samples"] == fast["compared"] == fast["bit_exact"] == n > 1000
    assert fast["forces_equal_recorded"] == n and fast["max_abs_diff"] == 0.0
    timing = {"elapsed_s", "x_real_time", "out"}
    assert {k: v for k, v in fast.items() if k not in timing} == {
        k: v for k, v in slow.items() if k not in timing
    }
    assert fast["truth"] is not None and fast["truth"]["n"] == n
    # the same messages, bytes and order in both --out files
    assert _messages(tmp_path / "c.mcap") == _messages(tmp_path / "r.mcap")
    # and the replayed file replays again, bit-exact
    again = replay(ReplayOptions(tmp_path / "c.mcap", progress=False))
    assert again["bit_exact"] == again["samples"] == n


def test_another_calibration_replays_alike_on_both_paths(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    """With forces that are not the recorded ones (another gain) the two paths still agree
    on every figure (the tare's 'before' window never closes)."""
    rec = runs["tare"]
    with open_recording(rec) as r:
        text = r.info.calibration_toml
    cal = tmp_path / "cal.toml"
    cal.write_text(re.sub(r"gain_n_per_count = \[[^\]]*\]", "gain_n_per_count = 0.0101", text))
    opts = {"calibration_path": cal, "progress": False, "force_calibration": True}
    fast = replay(ReplayOptions(rec, **opts))
    slow = replay(ReplayOptions(rec, by_record=True, **opts))
    timing = {"elapsed_s", "x_real_time"}
    assert {k: v for k, v in fast.items() if k not in timing} == {
        k: v for k, v in slow.items() if k not in timing
    }
    assert fast["bit_exact"] < fast["samples"] and fast["forces_equal_recorded"] == 0


def test_a_recording_without_estimates_replays_alike_on_both_paths(tmp_path: Path) -> None:
    from continuum_wrench.daq.rig import load_calibration, load_robot
    from continuum_wrench.logging import BackboneState, LoadCellRaw, McapRecorder, RecordingInfo

    model, robot = load_robot(None)
    cal, cal_text = load_calibration(None, model.n_segments)
    path = tmp_path / "raw_only.mcap"
    names = [f"s{s}b{b}" for s in (1, 2, 3) for b in (1, 2, 3)]
    with McapRecorder(path, RecordingInfo(robot_config_toml=robot, calibration_toml=cal_text)) as r:
        for i in range(50):
            counts = [2048 + i + k for k in range(9)]
            stamp = 10**9 + i * 10**6 // (1 + (i == 20))  # one stamp out of order
            r.publish(LoadCellRaw.topic, stamp, LoadCellRaw(i, counts, [0] * 9))
            if i % 7:  # some raw samples without a state: unpaired
                forces = cal.load_cells.to_n(counts)
                r.publish(BackboneState.topic, stamp, BackboneState(names, POSITIONS[0], forces))
    fast = replay(ReplayOptions(path, progress=False, out_path=tmp_path / "c.mcap"))
    slow = replay(ReplayOptions(path, progress=False, out_path=tmp_path / "r.mcap", by_record=True))
    timing = {"elapsed_s", "x_real_time", "out"}
    assert {k: v for k, v in fast.items() if k not in timing} == {
        k: v for k, v in slow.items() if k not in timing
    }
    assert fast["compared"] == 0 and fast["unpaired"] > 0 and fast["samples"] > 30
    assert _messages(tmp_path / "c.mcap") == _messages(tmp_path / "r.mcap")
