"""The public API is pinned: the names the top-level package and each subpackage export.

Adding or removing an exported name fails here until the set below is changed on purpose.
Every public module (not ``__init__``, ``__main__`` or ``_private``) has an ``__all__``,
and every name in every ``__all__`` exists.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import continuum_wrench

SRC = Path(continuum_wrench.__file__).resolve().parent
TESTS = Path(__file__).resolve().parent

#: private modules that tests still reach into, each owned by another part of issue 16:
#: the math kernels (estimation._fast)
PRIVATE_IMPORTS_LEFT = {
    ("continuum_wrench.estimation", "_fast"),
    # the compiled twist kernel's own test (tests/estimation/test_twist_jit.py)
    ("continuum_wrench.estimation", "_twist_jit"),
    # the palpation stream's profile against the one quintic (tests/daq/test_minimum_jerk)
    ("continuum_wrench.experiments.palpation", "_Stream"),
}

TOP_LEVEL = {
    "Backend",
    "BackendConfig",
    "Calibration",
    "ContinuumWrenchError",
    "EstimateResult",
    "McapRecorder",
    "Recording",
    "RecordingInfo",
    "Rig",
    "RigOptions",
    "RobotModel",
    "Segment",
    "__version__",
    "open_backend",
    "open_recording",
}

SUBPACKAGES = {
    "actuation": {
        "ActuatorFeedback",
        "ActuatorSetpoints",
        "ActuatorState",
        "ActuatorStatus",
        "ChannelStatus",
        "Command",
        "DeviceCommand",
        "DeviceFault",
        "DeviceHeartbeat",
        "DeviceState",
        "FaultCode",
        "HostHeartbeat",
        "LoadCellSample",
        "Message",
    },
    "cli": {
        "COMMAND_MODULES",
        "EXIT_ERROR",
        "EXIT_FAILED",
        "EXIT_OK",
        "RUN_FAILURES",
        "build_parser",
        "main",
    },
    "daq": set(),
    "estimation": {"EstimateResult", "RobotModel", "Segment"},
    "experiments": set(),
    "host": {
        "CpuPlacement",
        "HostPolicy",
        "check_cpu",
        "fork_child",
        "leave_loop_cpu",
        "parse_cpu",
        "place_loop",
    },
    "logging": {
        "ARROW_M_PER_N",
        "BackboneState",
        "CAN_FRAME_MSGDEF",
        "CYCLE_TIMING_MSGDEF",
        "CanRx",
        "CanTx",
        "CycleTiming",
        "DISPLAY_TOPICS",
        "ESTIMATE_QUALITY_MSGDEF",
        "EstimateQuality",
        "Event",
        "FanOut",
        "IdleTimeSink",
        "JOINT_STATE_MSGDEF",
        "LOADCELL_RAW_MSGDEF",
        "LOADCELL_TARE_MSGDEF",
        "LOG_LEVELS",
        "LOG_MSGDEF",
        "LoadCellRaw",
        "LoadCellTare",
        "MARKER_ARRAY_MSGDEF",
        "McapRecorder",
        "POSE_STAMPED_MSGDEF",
        "QueuedSink",
        "RECORD_TYPES",
        "REPLAY_TOPICS",
        "RawMessage",
        "Recording",
        "RecordingInfo",
        "RecoverReport",
        "RerunSink",
        "RobotConfiguration",
        "RobotMarkers",
        "RobotShape",
        "SimTruthWrench",
        "Sink",
        "TELEOP_COUNTERS",
        "TELEOP_STATUS_MSGDEF",
        "TF_MESSAGE_MSGDEF",
        "TOPICS",
        "TeleopFeedback",
        "TeleopStatus",
        "TeleopTarget",
        "TeleopTip",
        "Tf",
        "TfStatic",
        "TopicRecord",
        "TopicSpec",
        "Transform",
        "View",
        "WRENCH_FRAME_ID",
        "WRENCH_STAMPED_MSGDEF",
        "WrenchEstimate",
        "check_record",
        "open_recording",
        "quaternion_xyzw_to_rotation",
        "recording_files",
        "recover",
        "rotation_to_quaternion_xyzw",
        "spec",
        "table",
    },
    "experiments.fidelity": {
        "BENCH_CONFIGS_DEG",
        "BENCH_DIRECTION",
        "BENCH_LOADS_G",
        "MODELS",
        "PAPER",
        "WELL_CONDITIONED",
        "FidelityOptions",
        "report_markdown",
        "run_bench",
        "run_grid",
        "write_study",
        # the cases (issue 15 item 4)
        "CaseOptions",
        "DeviceBench",
        "ESTIMATORS",
        "FRICTIONS_GF",
        "STATIC_OVER_COULOMB",
        "TARGETS",
        "TRUTHS",
        "bootstrap_ci",
        "calibrate_bench",
        "case_plan",
        "case_steps",
        "cases_markdown",
        "device_bench",
        "error_stats",
        "grid_errors",
        "grid_estimators",
        "quick_plan",
        "run_cases",
        "run_truth_grid",
        "truth_plant",
        "write_cases",
    },
    "experiments.palpation": {
        "DEFAULT_SCAN_TOML",
        "PalpationOptions",
        "PalpationPlan",
        "PointPlan",
        "PointResult",
        "PressController",
        "detect",
        "load_scan_plan",
        "min_clearance_m",
        "parse_scan_plan",
        "plan_scan",
        "point_result",
        "run_palpation",
        "run_palpation_sync",
        "sweep_clearance",
        "within_tolerances",
    },
    "sim_backend": set(),
    "sim_backend.devices": {
        "DeviceConfig",
        "DeviceModel",
        "FaultPlan",
        "Plant",
        "PlantFactory",
        "default_plant_factory",
    },
    "teleop": {
        "Event",
        "LinkReceiver",
        "MasterClient",
        "MasterLink",
        "MasterScript",
        "State",
        "TeleopConfig",
        "TeleopController",
        "load_key",
        "next_state",
        "write_key",
    },
}


def _modules() -> list[str]:
    return sorted(
        m.name
        for m in pkgutil.walk_packages(continuum_wrench.__path__, "continuum_wrench.")
        if not m.name.endswith(".__main__")
    )


def _is_public_module(name: str) -> bool:
    last = name.rsplit(".", 1)[-1]
    return not last.startswith("_") and not (SRC.parent / name.replace(".", "/")).is_dir()


def test_the_top_level_exports_exactly_the_pinned_names():
    assert len(continuum_wrench.__all__) == len(set(continuum_wrench.__all__))
    assert set(continuum_wrench.__all__) == TOP_LEVEL


def test_every_subpackage_is_pinned():
    packages = {
        str(p.parent.relative_to(SRC)).replace("/", ".") for p in SRC.rglob("__init__.py")
    } - {"."}
    assert packages == set(SUBPACKAGES)


@pytest.mark.parametrize("package", sorted(SUBPACKAGES))
def test_a_subpackage_exports_exactly_the_pinned_names(package):
    mod = importlib.import_module(f"continuum_wrench.{package}")
    assert len(mod.__all__) == len(set(mod.__all__))
    assert set(mod.__all__) == SUBPACKAGES[package]


def test_every_public_module_has_an_all():
    public = [m for m in _modules() if _is_public_module(m)]
    assert len(public) > 50  # the walk found the tree
    missing = [m for m in public if "__all__" not in vars(importlib.import_module(m))]
    assert missing == []


@pytest.mark.parametrize("name", ["continuum_wrench", *_modules()])
def test_every_name_in_an_all_exists(name):
    mod = importlib.import_module(name)
    absent = [n for n in getattr(mod, "__all__", ()) if not hasattr(mod, n)]
    assert absent == []


def test_the_top_level_names_are_the_defining_modules_objects():
    from continuum_wrench.daq.rig import Rig
    from continuum_wrench.errors import ContinuumWrenchError
    from continuum_wrench.estimation.model import RobotModel
    from continuum_wrench.logging.reader import open_recording

    assert continuum_wrench.Rig is Rig
    assert continuum_wrench.RobotModel is RobotModel
    assert continuum_wrench.open_recording is open_recording
    assert continuum_wrench.ContinuumWrenchError is ContinuumWrenchError
    assert set(continuum_wrench.__all__) <= set(dir(continuum_wrench))
    with pytest.raises(AttributeError, match="no_such_name"):
        continuum_wrench.no_such_name  # noqa: B018


def _test_imports() -> set[tuple[str, str]]:
    """(module, name) of every ``from continuum_wrench... import name`` in the tests."""
    out: set[tuple[str, str]] = set()
    for path in TESTS.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (
                isinstance(node, ast.ImportFrom)
                and node.level == 0
                and node.module is not None
                and node.module.split(".")[0] == "continuum_wrench"
            ):
                out.update((node.module, a.name) for a in node.names)
    return out


def test_tests_import_only_public_names():
    imports = _test_imports()
    assert len(imports) > 100  # the scan found the tests
    private = []
    for module, name in sorted(imports - PRIVATE_IMPORTS_LEFT):
        mod = importlib.import_module(module)
        if name in getattr(mod, "__all__", ()):
            continue
        sub = f"{module}.{name}"
        is_package = hasattr(mod, "__path__")
        if is_package and not name.startswith("_") and importlib.util.find_spec(sub) is not None:
            continue  # a public submodule
        private.append(sub)
    assert private == []
    assert PRIVATE_IMPORTS_LEFT <= imports  # an entry no longer needed is taken out


def test_importing_the_package_imports_none_of_its_modules():
    code = (
        "import sys, continuum_wrench; "
        "print(sorted(m for m in sys.modules if m.startswith('continuum_wrench')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "['continuum_wrench']"
