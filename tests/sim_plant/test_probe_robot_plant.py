"""The simulated rig with the robot truth plant, through both wire protocols: what probe
reads is what the plant says, unloaded and with a calibration weight on the probe."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from continuum_wrench.cli.probe import probe
from continuum_wrench.sim_backend.devices.model import DeviceConfig
from continuum_wrench.sim_backend.truth_plant import default_plant

IDEAL = DeviceConfig(gain_error_std=0.0, offset_error_std_counts=0.0, drift_std_counts_per_s=0.0)
# noise 0.5 gf plus the 5 mN quantisation step, per sample
SIGMA_N = math.hypot(0.5 * 9.80665e-3, 0.005 / math.sqrt(12))
# motion stays disabled, so the robot is straight: inside the dead band of the corrected
# truth kinematics (bends below theta_c / kappa) a tip load needs no backbone force, so this
# test uses the uncorrected truth (gravity, friction and preload stay on)
UNLOADED = {"plant": {"corrected": False}}
WEIGHT = {**UNLOADED, "load": [{"kind": "weight", "mass_g": 40.0, "direction": [1.0, 0.0, 0.0]}]}


def expected_forces(scenario):
    """The plant's backbone forces with the actuators at home (motion disabled)."""
    return default_plant(3, scenario).forces_n(0, np.zeros(9))


@pytest.mark.parametrize("url", ["sim://", "sim+serial://"])
def test_probe_reads_what_the_truth_plant_says(url):
    loaded = asyncio.run(probe(url, 0.6, device_config=IDEAL, scenario=WEIGHT))
    unloaded = asyncio.run(probe(url, 0.6, device_config=IDEAL, scenario=UNLOADED))
    for report, scenario in ((loaded, WEIGHT), (unloaded, UNLOADED)):
        assert report["gaps"] == 0 and report["frame_errors"] == 0
        mean = np.array([c["mean_n"] for c in report["channels"]])
        tol = 6 * SIGMA_N / math.sqrt(report["samples"]) + 1e-6
        np.testing.assert_allclose(mean, expected_forces(scenario), atol=tol)
    # a 40 g lateral pull on a straight robot bends it: forces change by tenths of newtons
    change = np.array([c["mean_n"] for c in loaded["channels"]]) - np.array(
        [c["mean_n"] for c in unloaded["channels"]]
    )
    assert np.max(np.abs(change)) > 0.05
