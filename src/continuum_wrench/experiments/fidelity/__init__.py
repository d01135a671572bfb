"""Fidelity study: the estimators against model-independent truths (issues 7 and 15).

**Cases** (``fidelity.cases``, issue 15): every truth (arc; cosserat at hole_fit 0 and 1;
rods) x every estimator (paper, twist), on the Experiment I bench through the simulated
board's device model (two friction levels; calibrated on C1 and C2, C3 held out) and on a
grid of configurations x loads; ``case_output`` writes their tables and figures. The
study's JSON contract is theirs: ``{"bench": [{"truth", "estimator", "friction_gf",
"force_std_g", "moment_std_mNm", ...}], "grid": [{"truth", "estimator", "force_p95_g",
"moment_p95_mNm", "n", ...}], ...}``.

**First-order part** (issue 7, below): the paper's estimator, ideal and corrected, against
the first-order Cosserat truth.

The truth is the static Cosserat-rod model of ``sim_backend.cosserat`` (composite
cross-section; ``docs/cosserat.md``), not the circular-arc and energy model the estimator
is derived from (Xu & Simaan, IEEE T-RO 2010). Two parts:

1. **Grid.** ``n_configs`` configurations (seeded: bends uniform in 10-80 deg, bending planes
   uniform) and, at each, ``loads_per_config`` calibration weights (mass uniform in 0 ..
   ``max_load_g``, direction uniform on the sphere) at the tip of a ``probe_length_m`` probe,
   so the moments are those of the probe. The actuators hold q = J(psi) of the ideal model
   (eq. 10) and the Cosserat robot deflects. The estimator sees q and the true backbone forces
   (no load-cell noise or friction: only the model-form error) and estimates with eq. (17),
   ideal (``RobotModel.reference()``) and corrected (``reference(corrected=True)``, Table II's
   kappa, theta_c). Errors are reported *tared* (the bench's way: minus the estimate of the
   unloaded robot at the same q) and *raw*. "Explained by eq. (22)" is the fraction of error
   components within the tight per-component bound ``component_bound(e)`` for a load-cell
   error e (default 0.5 gram-force, the paper's A/D resolution).
2. **Bench.** The Experiment I default plan (Table III configurations, 15/25/35/45 g at a 25 mm
   probe, pulled along -z) against the Cosserat *plant* with its friction, statically: move
   there, tare, hang each weight, read the forces, estimate. Ideal, corrected, and with a
   calibration (kappa_t, theta_tc by ``estimation.calibration.fit_calibration``) fitted on
   other configurations of the same robot (``calibration_configs``, seeded) when that module
   is available.

Outputs (``write_study``): ``fidelity.csv``, ``bench.csv``, ``summary.json``, ``report.md``
and PNG maps of the errors over the workspace and histograms.
"""

from continuum_wrench.experiments.fidelity import case_output as _case_output
from continuum_wrench.experiments.fidelity import cases as _cases
from continuum_wrench.experiments.fidelity import output as _output
from continuum_wrench.experiments.fidelity import study as _study
from continuum_wrench.experiments.fidelity.case_output import *  # noqa: F403
from continuum_wrench.experiments.fidelity.cases import *  # noqa: F403
from continuum_wrench.experiments.fidelity.output import *  # noqa: F403
from continuum_wrench.experiments.fidelity.study import *  # noqa: F403

#: the modules' public names, listed once there
__all__ = [*_study.__all__, *_output.__all__, *_cases.__all__, *_case_output.__all__]
