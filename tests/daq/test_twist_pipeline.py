"""The twist estimator in the service: ``--estimator twist`` on the commands, the
calibration's ``[twist]`` table, and a live run that replays bit for bit."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from continuum_wrench.actuation.units import Calibration, TwistStiffnessTable
from continuum_wrench.cli import build_parser
from continuum_wrench.daq.pipeline import Estimator, TwistEstimator, make_estimator
from continuum_wrench.daq.replay import ReplayOptions, replay
from continuum_wrench.daq.runner import RunOptions, run_service
from continuum_wrench.daq.supervisor import Supervisor, SupervisorConfig
from continuum_wrench.errors import ConfigError, InputError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import compiled_available

PSI = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
TABLE = TwistStiffnessTable(
    (4.5e-3, 1.4e-3, 3.3e-4), (1.0e-2, 3.0e-3, 7.0e-4), (5e-6, 1.3e-5, 1.5e-5), (0.1,) * 9
)


def test_twist_table_round_trips_and_is_checked() -> None:
    cal = Calibration(twist=TABLE)
    import tomllib

    again = Calibration.from_mapping(tomllib.loads(cal.to_toml()), 3)
    assert again.twist == TABLE
    assert Calibration.from_mapping({}, 3).twist is None
    with pytest.raises(ConfigError, match=r"\[twist\]"):
        Calibration.from_mapping({"twist": {"ei_nm2": [1.0] * 3, "gj": 1}}, 3)
    with pytest.raises(ConfigError, match="gj_nm2"):
        Calibration.from_mapping({"twist": {"ei_nm2": [1.0] * 3}}, 3)
    with pytest.raises(ConfigError, match=r"3 channels|values"):
        bad = {"ei_nm2": [1.0] * 2, "gj_nm2": [1.0] * 3, "compliance_m_n": [0.0] * 3}
        Calibration.from_mapping({"twist": bad}, 3)


def test_the_twist_table_carries_its_elements_per_segment_to_the_estimator() -> None:
    """A stiffness fitted for p elements per segment is written with them, read back with
    them, and the estimator built from the file runs them; a bad count is refused by name."""
    import tomllib
    from dataclasses import replace

    three = replace(TABLE, pieces=3)
    text = Calibration(twist=three).to_toml()
    assert "pieces = 3" in text
    again = Calibration.from_mapping(tomllib.loads(text), 3)
    assert again.twist == three
    # a file from before (no pieces) is one element per segment, and is written unchanged
    assert "pieces" not in Calibration(twist=TABLE).to_toml()
    est = make_estimator(RobotModel.reference(), "twist", again)
    assert isinstance(est, TwistEstimator)
    kernel = "compiled" if compiled_available() else "reference"
    assert est.twist.pieces == 3 and est.twist.kernel == kernel
    assert (
        make_estimator(RobotModel.reference(), "twist", Calibration(twist=TABLE)).twist.pieces == 1
    )
    for bad in (0, 9, 2.0, "3", True):
        table = {"ei_nm2": [1e-3] * 3, "gj_nm2": [1e-3] * 3, "compliance_m_n": [0.0] * 3}
        with pytest.raises(ConfigError, match=r"\[twist\] pieces"):
            Calibration.from_mapping({"twist": {**table, "pieces": bad}}, 3)


def test_make_estimator_and_the_twist_estimate_is_a_function_of_its_inputs() -> None:
    model = RobotModel.reference()
    assert isinstance(make_estimator(model), Estimator)
    with pytest.raises(InputError, match="unknown estimator"):
        make_estimator(model, "kalman")
    est = make_estimator(model, "twist", Calibration(twist=TABLE))
    assert isinstance(est, TwistEstimator)
    q = model.joint_values(PSI)
    rng = np.random.default_rng(0)
    taus = model.backbone_forces(PSI, [0.0, 0.0, -0.2, 0.0, 0.0, 0.0]) - 1.0
    taus = taus + rng.normal(0, 1e-3, (4, 9))
    first = [est(q, t) for t in taus]
    again = [make_estimator(model, "twist", Calibration(twist=TABLE))(q, t) for t in taus[::-1]]
    for a, b in zip(first, again[::-1], strict=True):
        assert a.force_n.tobytes() == b.force_n.tobytes()
        assert a.torque_nm.tobytes() == b.torque_nm.tobytes()
        assert a.force_bound_n == b.force_bound_n and a.configuration_ok
    # the bound carries the model term: larger than eq. (22) alone
    from dataclasses import replace

    plain = make_estimator(model, "twist", Calibration(twist=replace(TABLE, std=())))
    assert plain(q, taus[0]).force_bound_n < first[0].force_bound_n
    with pytest.raises(InputError, match="finite"):
        est(q, np.full(9, np.nan))


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--estimator", "twist"],
        ["bench", "run", "--out", "x", "--estimator", "twist"],
        ["calibrate", "--from", "x", "--out", "c.toml", "--estimator", "twist"],
        ["replay", "a.mcap", "--estimator", "twist"],
        ["palpate", "--out", "x", "--estimator", "twist"],
        ["teleop", "--key", "k", "--estimator", "twist"],
    ],
)
def test_every_command_takes_the_estimator(argv: list[str]) -> None:
    args = build_parser().parse_args(argv)
    assert args.estimator == "twist"
    default = build_parser().parse_args([a for a in argv if a not in ("--estimator", "twist")])
    assert default.estimator == (None if argv[0] == "replay" else "paper")


def test_a_twist_run_replays_bit_exact(tmp_path) -> None:
    rec = tmp_path / "run.mcap"
    summary = asyncio.run(
        run_service(
            RunOptions(
                backend_url="sim://?clock=virtual",
                record_path=rec,
                # bent: at the straight pose the wrench is not observable (the paper's
                # estimate is invalid), and a start from W = 0 alone did not converge there
                psi_deg=(40.0, 0.0, 30.0, 90.0, 20.0, 180.0),
                move_duration_s=0.1,
                duration_s=0.3,
                status=False,
                estimator="twist",
                supervisor=Supervisor(SupervisorConfig(stale_after_s=2.0, overrun_budget_s=2.0)),
            )
        )
    )
    assert summary["samples"] > 50
    s = replay(ReplayOptions(rec, progress=False))
    assert s["estimator"] == "twist"
    assert s["compared"] == s["samples"] == s["bit_exact"] > 50
    paper = replay(ReplayOptions(rec, progress=False, estimator="paper"))
    assert paper["bit_exact"] < paper["compared"]
