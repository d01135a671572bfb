"""The twist estimator's compiled kernel (estimation._twist_jit, numba; issue 15 speed): the
numpy fast path's numbers, every sample its own bits in any batch, compiled before the first
estimate, and the numpy fallback where numba is missing."""

from __future__ import annotations

import itertools
import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import TwistModel, compiled_available, nominal_stiffness

numba = pytest.importorskip("numba")

FIELDS = ("wrench", "curvature", "sensitivity", "model_sensitivity", "residual",
          "paper_wrench", "valid", "condition", "stable", "twist_wrench")  # fmt: skip
PSI_C1 = np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0])


def _samples(model: RobotModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random bent poses (10-80 deg) with random loads, then a hold (the positions of
    sample 0, other forces), a straight robot (its Newton matrix singular) and a robot
    with its middle segment straight."""
    rng = np.random.default_rng(seed)
    psi = np.empty((n, 6))
    psi[:, 0::2] = np.radians(90.0 - rng.uniform(10, 80, (n, 3)))
    psi[:, 1::2] = rng.uniform(-np.pi, np.pi, (n, 3))
    w = rng.normal(0, 0.1, (n, 6)) * [1, 1, 1, 0.01, 0.01, 0.01]
    q, tau = model.joint_values(psi), model.backbone_forces(psi, w) - 1.0
    mid = PSI_C1.copy()
    mid[2:4] = [np.pi / 2, 0.0]
    extra_q = np.stack([q[0], np.zeros(9), model.joint_values(mid)])
    extra_tau = np.stack([tau[0] + rng.normal(0, 5e-3, 9), np.full(9, -1.0), tau[1]])
    return np.concatenate([q, extra_q]), np.concatenate([tau, extra_tau])


@pytest.fixture(scope="module")
def models() -> tuple[TwistModel, TwistModel]:
    model = RobotModel.reference()
    st_ = nominal_stiffness(model).scaled(gj=3.0)
    return TwistModel(model, st_), TwistModel(model, st_, method="fast")


def _same_bits(a, b, i: int) -> bool:
    return all(
        np.asarray(getattr(a, f)).tobytes() == np.asarray(getattr(b, f)[i]).tobytes()
        for f in FIELDS
    )


def test_a_kernel_that_does_not_compile_fails_at_construction_naming_the_fix(
    models, monkeypatch
) -> None:
    """A numba that cannot compile the kernel (a version that does not match numpy): the
    constructor's warm-up raises DependencyMissingError naming the fix, not numba's
    traceback from the first live estimate; the next construction tries again."""
    import numba

    from continuum_wrench.errors import DependencyMissingError
    from continuum_wrench.estimation import _twist_jit, twist

    def broken(*args: object) -> None:
        raise numba.core.errors.TypingError("Failed in nopython mode pipeline (frontend)")

    compiled, _ = models
    monkeypatch.setattr(_twist_jit, "solve_batch", broken)
    monkeypatch.setitem(twist._JIT, "warm", False)  # this process compiled it already
    with pytest.raises(DependencyMissingError, match=r"did not compile.*TypingError"):
        TwistModel(compiled.model, method="compiled")
    assert twist._JIT["warm"] is False

    def ours(*args: object) -> None:  # not numba's: passes through as it is
        raise ZeroDivisionError("a bug of ours")

    monkeypatch.setattr(_twist_jit, "solve_batch", ours)
    with pytest.raises(ZeroDivisionError, match="a bug of ours"):
        TwistModel(compiled.model, method="compiled")


def test_the_compiled_kernel_is_the_default_and_compiled_ahead(models) -> None:
    compiled, fast = models
    assert compiled_available()
    assert compiled.kernel == "compiled" and compiled.method == "compiled"
    assert fast.kernel == "fast"
    model = compiled.model
    assert TwistModel(model, method="reference").kernel == "reference"
    assert TwistModel(model, pieces=2).kernel == "compiled"  # any elements per segment
    from continuum_wrench.estimation import _twist_jit

    # the constructor compiled it: the loop's first estimate calls machine code
    assert len(_twist_jit.solve_batch.signatures) >= 1
    assert compiled.warm_up() == 0.0  # once per process
    assert fast.warm_up() == 0.0
    again = pickle.loads(pickle.dumps(compiled))  # a replay worker's copy: its own kernel
    assert again == compiled and again.kernel == "compiled"
    q = model.joint_values(PSI_C1)
    one, two = again.estimate(q, np.full(9, -1.0)), compiled.estimate(q, np.full(9, -1.0))
    assert one.twist_wrench.tobytes() == two.twist_wrench.tobytes()


def test_compiled_agrees_with_the_numpy_fast_path(models) -> None:
    compiled, fast = models
    q, tau = _samples(compiled.model, 150, 21)
    a, b = compiled.estimate_batch(q, tau), fast.estimate_batch(q, tau)
    np.testing.assert_array_equal(a.paper_wrench, b.paper_wrench)
    np.testing.assert_array_equal(a.stable, b.stable)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert 0.3 < np.mean(a.valid) < 1.0  # the set has converged and fallen-back samples
    # the straight robot (a singular Newton matrix: the pseudo-inverse), both alike
    assert not a.valid[-2] and np.all(np.isfinite(a.wrench[-2]))
    np.testing.assert_allclose(a.wrench[-2], b.wrench[-2], rtol=1e-12, atol=1e-12)
    ok = a.valid
    for f in ("wrench", "twist_wrench", "curvature"):
        x, y = getattr(a, f)[ok], getattr(b, f)[ok]
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.abs(y).max(), err_msg=f)
    np.testing.assert_array_equal(a.wrench[~ok], b.wrench[~ok])  # the paper's, both
    for f in ("sensitivity", "model_sensitivity"):
        # from the forward-difference Newton matrix: a rounding difference of its statics
        # is 1/h = 1e5 larger there (on the reference install the bits are the same)
        x, y = getattr(a, f)[ok], getattr(b, f)[ok]
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-7 * np.abs(y).max(), err_msg=f)
    # the hold (the same positions as sample 0): the paper's terms reused, its own answer
    assert a.valid[-3] == b.valid[-3]
    np.testing.assert_allclose(a.wrench[-3], b.wrench[-3], rtol=1e-12, atol=1e-14)


_Q, _TAU = _samples(RobotModel.reference(), 37, 4)


@pytest.fixture(scope="module")
def singles(models) -> list:
    return [models[0].estimate(q, t) for q, t in zip(_Q, _TAU, strict=True)]


@settings(max_examples=20, deadline=None)
@given(cuts=st.lists(st.integers(1, len(_Q) - 1), max_size=6, unique=True))
def test_compiled_batch_is_each_samples_own_bits(models, singles, cuts: list[int]) -> None:
    compiled = models[0]
    edges = [0, *sorted(cuts), len(_Q)]
    for lo, hi in itertools.pairwise(edges):
        part = compiled.estimate_batch(_Q[lo:hi], _TAU[lo:hi])
        for i in range(lo, hi):
            assert _same_bits(singles[i], part, i - lo), i


_NO_NUMBA = """
import json, sys, warnings
sys.modules["numba"] = None  # numba not installed: importing it raises ImportError
import numpy as np
from continuum_wrench.estimation import RobotModel
from continuum_wrench.estimation.twist import TwistModel, compiled_available
model = RobotModel.reference()
q = model.joint_values(np.radians([60.0, -45.0, 30.0, 0.0, 10.0, 150.0]))
tau = np.linspace(-1.2, -0.8, 9)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    tm = TwistModel(model)
    again = TwistModel(model)
res, ref = tm.estimate(q, tau), TwistModel(model, method="fast").estimate(q, tau)
print(json.dumps({
    "kernel": tm.kernel, "available": compiled_available(),
    "warnings": [str(w.message) for w in caught],
    "same": bool(np.array_equal(res.twist_wrench, ref.twist_wrench)
                 and np.array_equal(res.sensitivity, ref.sensitivity)),
}))
"""


def test_without_numba_the_numpy_fast_path_runs_with_one_warning() -> None:
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(__file__), "..", "..", "src")
    env["PYTHONPATH"] = os.pathsep.join([os.path.abspath(src), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-c", _NO_NUMBA], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["kernel"] == "fast" and not got["available"] and got["same"]
    assert len(got["warnings"]) == 1  # once per process, not per model
    assert "pip install 'continuum-wrench[twist]'" in got["warnings"][0]
