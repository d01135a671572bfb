"""The twist estimator's compiled kernel for more than one element per segment
(``_twist_jit.solve_batch_pieces``, numba; issue 15 speed): the reference Newton's numbers
to rounding, every sample its own bits in any batch, and the reference where asked for or
where numba is missing."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation import twist as tw
from continuum_wrench.estimation.twist import TwistModel, nominal_stiffness

numba = pytest.importorskip("numba")

FIELDS = ("wrench", "curvature", "sensitivity", "model_sensitivity", "residual",
          "paper_wrench", "valid", "condition", "stable", "twist_wrench")  # fmt: skip
PSI_C1 = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])
PSI_BENT = np.radians([15.0, 20.0, 20.0, -100.0, 15.0, 170.0])  # 75, 70 and 75 deg bends


def _samples(model: RobotModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random bent poses (10-80 deg) with random loads, then sideways loads (a force
    across the tip: twists), a strongly bent pose with a hanging and a sideways load, a
    hold (sample 0's positions, other forces) and a straight robot (its Newton matrix
    singular)."""
    rng = np.random.default_rng(seed)
    psi = np.empty((n, 6))
    psi[:, 0::2] = np.radians(90.0 - rng.uniform(10, 80, (n, 3)))
    psi[:, 1::2] = rng.uniform(-np.pi, np.pi, (n, 3))
    w = rng.normal(0, 0.1, (n, 6)) * [1, 1, 1, 0.01, 0.01, 0.01]
    psi = np.concatenate([psi, [PSI_C1, PSI_C1, PSI_BENT, PSI_BENT]])
    extra = [[0.0, 0.3, 0.0, -0.004, 0.0, 0.006], [0.25, 0.0, 0.0, 0.0, 0.0, 0.0],
             [0.0, 0.0, -0.3, 0.0, 0.0, 0.0], [0.0, 0.2, 0.0, 0.0, 0.0, 0.0]]  # fmt: skip
    w = np.concatenate([w, extra])
    q, tau = model.joint_values(psi), model.backbone_forces(psi, w) - 1.0
    q = np.concatenate([q, [q[0], np.zeros(9)]])
    tau = np.concatenate([tau, [tau[0] + rng.normal(0, 5e-3, 9), np.full(9, -1.0)]])
    return q, tau


def _stiffness(pieces: int):
    return nominal_stiffness(RobotModel.reference(), pieces=pieces).scaled(gj=3.0)


@pytest.fixture(scope="module", params=[2, 3])
def pair(request) -> tuple[TwistModel, TwistModel]:
    model = RobotModel.reference()
    st = _stiffness(request.param)
    return TwistModel(model, st), TwistModel(model, st, method="reference")


def test_the_compiled_kernel_runs_for_more_pieces_and_the_reference_when_asked() -> None:
    model = RobotModel.reference()
    three = TwistModel(model, pieces=3)
    assert three.kernel == "compiled" and three.pieces == 3
    assert three.warm_up() == 0.0  # the constructor compiled (or loaded) it, once a process
    from continuum_wrench.estimation import _twist_jit

    assert len(_twist_jit.solve_batch_pieces.signatures) >= 1
    assert TwistModel(model, pieces=3, method="reference").kernel == "reference"
    assert TwistModel(model, pieces=2, method="fast").kernel == "reference"  # numpy: 1 only
    assert TwistModel(model, pieces=1).kernel == "compiled"
    assert TwistModel(model, pieces=8).kernel == "compiled"


def _newton_inputs(tm: TwistModel, q: np.ndarray, tau: np.ndarray, w_start: np.ndarray):
    """``TwistModel._fast``'s kernel inputs (an uncorrected model) with the start w_start."""
    qg = q - tm._k["comp"] * tau
    qc = np.ascontiguousarray(qg.T).reshape(3, 3, -1)
    qloc = qc.copy()
    qloc[1:] -= qc[:-1]
    ws = np.ascontiguousarray(w_start.T)
    n = q.shape[0]
    return qloc, np.ascontiguousarray(tau.T), ws, ws, np.ones(n, bool), np.ones(n)


def test_from_the_references_start_the_kernel_is_the_reference_newton(pair) -> None:
    """The same start (the reference's paper estimate at q - c tau), the same Newton: the
    same flags on every sample, and the numbers to rounding."""
    compiled, ref = pair
    q, tau = _samples(compiled.model, 24, 31)
    q, tau = q[:-1], tau[:-1]  # (the straight robot: below)
    b = ref._solve_from(q, tau, True)
    a = tw._compiled_solve(compiled._k, compiled.iterations, *_newton_inputs(compiled, q, tau,
                           b.paper_wrench))  # fmt: skip
    conv = b.residual < 1e-10
    assert conv.sum() >= 10 and (~conv).sum() >= 1  # both kinds
    np.testing.assert_array_equal(a.residual < 1e-4, b.residual < 1e-4)
    np.testing.assert_array_equal(a.stable[conv], b.stable[conv])
    for f, tol in (("twist_wrench", 1e-11), ("curvature", 1e-11), ("sensitivity", 1e-6),
                   ("model_sensitivity", 1e-6)):  # fmt: skip
        x, y = getattr(a, f)[conv], getattr(b, f)[conv]
        scale = np.abs(y).reshape(len(y), -1).max(axis=1)
        dev = np.abs(x - y).reshape(len(y), -1).max(axis=1) / scale
        assert dev.max() < tol, (f, dev.max())


def test_compiled_agrees_with_the_reference(pair) -> None:
    """End to end: the two start from the paper's estimate at q (the compiled kernel, as
    with one element) and at q - c tau (the reference), so a few samples find another
    equilibrium; where both converged to the same one, the numbers to rounding."""
    compiled, ref = pair
    q, tau = _samples(compiled.model, 30, 17)
    a, b = compiled.estimate_batch(q, tau), ref.estimate_batch(q, tau)
    assert np.mean(a.valid == b.valid) > 0.9
    both = (a.residual < 1e-10) & (b.residual < 1e-10)
    dev = np.abs(a.twist_wrench - b.twist_wrench).max(axis=1)
    dev = dev / np.abs(b.twist_wrench).max(axis=1)
    same = both & (dev < 1e-6)
    assert both.sum() >= 20 and np.mean(same[both]) > 0.9
    assert dev[same].max() < 1e-11
    # the sideways loads and the strongly bent pose: converged alike, and then the same
    # (three elements do not converge there, the reference neither: the model's)
    np.testing.assert_array_equal(a.residual[-6:-2] < 1e-4, b.residual[-6:-2] < 1e-4)
    np.testing.assert_array_equal(same[-6:-2], both[-6:-2])
    assert both[-6:-4].all() and (compiled.pieces != 2 or both[-4:-2].all())
    np.testing.assert_array_equal(a.stable[same], b.stable[same])
    np.testing.assert_allclose(a.curvature[same], b.curvature[same], rtol=0, atol=1e-9)
    for f in ("sensitivity", "model_sensitivity"):
        x, y = getattr(a, f)[same], getattr(b, f)[same]
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-6 * np.abs(y).max(), err_msg=f)
    # the straight robot (singular: the pseudo-inverse, an axial force not observable, so
    # either's twist wrench is one of many): not valid, finite
    assert not a.valid[-1] and not b.valid[-1] and np.all(np.isfinite(a.wrench[-1]))
    ok = a.stable & (a.residual < 1e-4)  # elsewhere the paper's estimate
    np.testing.assert_array_equal(a.wrench[~ok], a.paper_wrench[~ok])


def test_a_batch_is_each_samples_own_bits(pair) -> None:
    compiled = pair[0]
    q, tau = _samples(compiled.model, 12, 5)
    batch = compiled.estimate_batch(q, tau)
    assert 0 < np.sum(batch.valid) < len(q)  # converged and fallen-back samples
    parts = [compiled.estimate_batch(q[:7], tau[:7]), compiled.estimate_batch(q[7:], tau[7:])]
    for i in range(len(q)):
        one = compiled.estimate(q[i], tau[i])
        part = parts[0] if i < 7 else parts[1]
        j = i if i < 7 else i - 7
        for f in FIELDS:
            want = np.asarray(getattr(batch, f)[i]).tobytes()
            assert np.asarray(getattr(one, f)).tobytes() == want, (i, f)
            assert np.asarray(getattr(part, f)[j]).tobytes() == want, (i, f)


_NO_NUMBA = """
import json, sys, warnings
sys.modules["numba"] = None  # numba not installed: importing it raises ImportError
import numpy as np
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import TwistModel
model = RobotModel.reference()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    kernels = [TwistModel(model, pieces=p).kernel for p in (3, 2, 1)]
print(json.dumps({"kernels": kernels, "warnings": [str(w.message) for w in caught]}))
"""


def test_without_numba_more_pieces_run_the_reference_with_one_warning() -> None:
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(__file__), "..", "..", "src")
    env["PYTHONPATH"] = os.pathsep.join([os.path.abspath(src), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-c", _NO_NUMBA], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["kernels"] == ["reference", "reference", "fast"]
    assert len(got["warnings"]) == 1
    assert "pip install 'continuum-wrench[twist]'" in got["warnings"][0]
