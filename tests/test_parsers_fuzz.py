"""Fuzzing the file parsers: robot, calibration, scenario, bench plan and scan plan (issue 14).

Each valid example document is mutated (wrong types, huge and non-finite numbers, missing
and unknown keys and tables, wrong array lengths, many repeated tables) or its TOML text is
damaged, written to a file and read by the real loader. Whatever comes in, the only errors
that may come out are the project's typed ones (``errors.ContinuumWrenchError``), with a
one-line message. A scenario that passes validation must also build the simulated board
and run its first ticks (faults fired) without any other error.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from continuum_wrench.actuation.units import Calibration
from continuum_wrench.daq.runner import calibration_toml
from continuum_wrench.errors import ContinuumWrenchError
from continuum_wrench.estimation import RobotModel
from continuum_wrench.experiments.bench import DEFAULT_PLAN_TOML, load_plan
from continuum_wrench.experiments.palpation import DEFAULT_SCAN_TOML, load_scan_plan
from continuum_wrench.sim_backend.devices.backends import build_model, load_scenario

DATA = resources.files("continuum_wrench.data")

# ---------------------------------------------------------------------- a small TOML writer


def _key(k: str) -> str:
    bare = k and all(c.isalnum() or c in "_-" for c in k) and k.isascii()
    return k if bare else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict[str, Any]) -> str:
    """TOML text for a document (top-level tables and arrays of tables as sections)."""
    head, body = [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            body.append(f"[{_key(k)}]")
            body += [f"{_key(a)} = {_value(b)}" for a, b in v.items()]
        elif isinstance(v, list) and v and all(isinstance(t, dict) for t in v):
            for t in v:
                body.append(f"[[{_key(k)}]]")
                body += [f"{_key(a)} = {_value(b)}" for a, b in t.items()]
        else:
            head.append(f"{_key(k)} = {_value(v)}")
    return "\n".join(head + body) + "\n"


# ---------------------------------------------------------------------- the valid examples

ROBOT = tomllib.loads(DATA.joinpath("reference_robot.toml").read_text())
CALIBRATION = tomllib.loads(calibration_toml(Calibration.default(3)))
CALIBRATION_KIN = {**CALIBRATION, "kinematics": {"kappa": 1.05, "theta_c_deg": [2.0, 1.0, 0.5]}}
DEMO_SCENARIO = tomllib.loads(DATA.joinpath("demo_scenario.toml").read_text())
FAULT_SCENARIO = {
    "plant": {"corrected": False, "gravity": False, "update_period_s": 0.005},
    "device": {"host_heartbeat_timeout_s": 2.0, "sample_period_s": 0.002, "gain_error_std": 0.0},
    "faults": {
        "stuck_channels": [1, 4],
        "stuck_at_s": 0.5,
        "saturated_channels": [7],
        "heartbeat_gap_at_s": 1.0,
        "heartbeat_gap_s": 0.2,
        "actuator_fault_at_s": 2.0,
        "actuator_fault_index": 3,
        "actuator_fault_code": "driver",
        "drop_rate": 0.01,
        "seed": 4,
    },
    "load": [
        {"kind": "spring", "stiffness_n_m": 300.0, "point_m": [0, 0, 0.1], "normal": [0, 0, -1]},
        {"kind": "wrench", "wrench": [0.1, 0, 0, 0, 0, 0], "start_s": 1.0, "ramp_s": 0.5},
        {"kind": "tissue", "start_s": 0.0},
    ],
}
BENCH = tomllib.loads(DEFAULT_PLAN_TOML)
SCAN = tomllib.loads(DEFAULT_SCAN_TOML)

# ---------------------------------------------------------------------- mutations

NASTY_NUMBERS = [
    0,
    -1,
    1,
    3,
    8,
    9,
    16,
    17,
    99,
    5000,
    2**53 + 1,
    2**63 - 1,
    -(2**63),
    10**40,
    -(10**40),
    0.0,
    -0.0,
    1e-300,
    5e-324,
    1e300,
    -1e300,
    1.7976931348623157e308,
    math.nan,
    math.inf,
    -math.inf,
]
UNKNOWN_KEYS = ["bogus", "length_mm", "mass_kg", "stuck_chanels", "x y", "", "ü"]

scalars = st.one_of(
    st.sampled_from(NASTY_NUMBERS),
    st.integers(min_value=-(2**64), max_value=2**64),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=6),
    st.sampled_from(["arc", "cosserat", "weight", "spring", "tissue", "wrench", "driver", "inf"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=10),
        st.dictionaries(st.sampled_from([*UNKNOWN_KEYS, "kind", "mass_g"]), inner, max_size=3),
    ),
    max_leaves=12,
)


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, (*prefix, i))
    return out


def _parent(doc: Any, path: tuple[Any, ...]) -> Any:
    for p in path[:-1]:
        doc = doc[p]
    return doc


@st.composite
def mutated(draw: st.DrawFn, base: dict[str, Any]) -> dict[str, Any]:
    """``base`` with 1-3 mutations (a deep copy; the examples stay intact)."""
    doc = json.loads(json.dumps(base))  # the bases hold only JSON-able values
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        op = draw(st.sampled_from(["replace", "delete", "add", "resize", "repeat", "retype"]))
        if not paths:
            op = "add"
        path = draw(st.sampled_from(paths)) if paths else ()
        parent = _parent(doc, path) if path else doc
        here = path[-1] if path else None
        if op == "replace":
            parent[here] = draw(values)
        elif op == "delete":
            del parent[here]
        elif op == "add":
            target = parent[here] if path and isinstance(parent[here], dict) else doc
            target[draw(st.sampled_from(UNKNOWN_KEYS))] = draw(values)
        elif op == "resize" and isinstance(parent[here], list):
            n = draw(st.integers(0, 40))
            old = parent[here]
            parent[here] = (old * (n // max(len(old), 1) + 1))[:n] if old else [0] * n
        elif op == "repeat" and isinstance(parent[here], list):
            parent[here] = parent[here] * draw(st.sampled_from([2, 6, 20]))
        elif op == "retype":
            v = parent[here]
            parent[here] = [v] if not isinstance(v, list) else (v[0] if v else {})
    return doc


@st.composite
def damaged_text(draw: st.DrawFn, base: dict[str, Any]) -> str:
    """The TOML text of ``base`` with a slice replaced by random characters."""
    text = dumps(base)
    i = draw(st.integers(0, len(text)))
    j = draw(st.integers(i, min(len(text), i + 12)))
    junk = draw(
        st.text(alphabet=st.sampled_from(list("[]{}=\"'#.,-+e0123456789\n \\x_")), max_size=8)
    )
    return text[:i] + junk + text[j:]


# ---------------------------------------------------------------------- the checks


def _only_typed_errors(load: Callable[[Path], Any], path: Path, text: str | bytes) -> Any:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    try:
        return load(path)
    except ContinuumWrenchError as exc:  # the only kind allowed out
        msg = str(exc)
        assert msg and "\n" not in msg, repr(msg)
        return None


def _robot(path: Path) -> Any:
    return RobotModel.from_toml(path)


def _calibration(path: Path) -> Any:
    return Calibration.from_toml(path, 3)


def _scenario(path: Path) -> Any:
    data = load_scenario(path, 3)
    # validated: it must build the board and run, its faults and loads fired, without error
    model = build_model(3, scenario=data)
    far = int(1e7 * 1e9) + 1  # past every fault time a scenario may give
    for t_ns in (0, 1_000_000, far, far + 1_000_000):
        model.tick(t_ns)
    assert np.all(np.isfinite(model.last_forces_n))
    return model


def _bench(path: Path) -> Any:
    return load_plan(path)


def _scan(path: Path) -> Any:
    return load_scan_plan(path)


CASES = [
    ("robot", _robot, ROBOT, 300),
    ("calibration", _calibration, CALIBRATION, 300),
    ("calibration+kinematics", _calibration, CALIBRATION_KIN, 200),
    ("scenario demo", _scenario, DEMO_SCENARIO, 150),
    ("scenario faults", _scenario, FAULT_SCENARIO, 200),
    ("bench plan", _bench, BENCH, 300),
    ("scan plan", _scan, SCAN, 250),
]
COUNTS: dict[str, int] = {}
ACCEPTED: dict[str, int] = {}  # of those, documents the loader took (and, scenarios, ran)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.mark.parametrize(("name", "load", "base", "_n"), CASES, ids=[c[0] for c in CASES])
def test_the_valid_examples_load(workdir, name, load, base, _n):
    (workdir / "ok.toml").write_text(dumps(base))
    assert load(workdir / "ok.toml") is not None, name


def _fuzz(name: str, load: Callable[[Path], Any], strategy: Any, n: int, path: Path) -> None:
    COUNTS[name] = 0

    @settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(strategy)
    def run(doc: Any) -> None:
        COUNTS[name] += 1
        text = dumps(doc) if isinstance(doc, dict) else doc
        if _only_typed_errors(load, path, text) is not None:
            ACCEPTED[name] = ACCEPTED.get(name, 0) + 1

    run()
    assert COUNTS[name] > 0


@pytest.mark.parametrize(("name", "load", "base", "n"), CASES, ids=[c[0] for c in CASES])
def test_mutated_documents_raise_only_typed_errors(workdir, name, load, base, n):
    _fuzz(f"{name} (mutated)", load, mutated(base), n, workdir / "doc.toml")


@pytest.mark.parametrize(("name", "load", "base", "n"), CASES, ids=[c[0] for c in CASES])
def test_damaged_text_raises_only_typed_errors(workdir, name, load, base, n):
    _fuzz(f"{name} (text)", load, damaged_text(base), max(20, n // 3), workdir / "doc.toml")


@pytest.mark.parametrize(
    "raw",
    [b"\xff\xfe[robot]\n", b"a = " + b"9" * 5000 + b"\n", b"a = " + b"[" * 5000 + b"]" * 5000],
    ids=["not-utf8", "5000-digit-int", "deep-nesting"],
)
@pytest.mark.parametrize(("name", "load", "base", "_n"), CASES, ids=[c[0] for c in CASES])
def test_unparsable_bytes_raise_only_typed_errors(workdir, raw, name, load, base, _n):
    assert _only_typed_errors(load, workdir / "raw.toml", raw) is None


def test_report_counts(capsys):
    with capsys.disabled():
        print("\nfuzz examples:", json.dumps(COUNTS), "accepted:", json.dumps(ACCEPTED))
