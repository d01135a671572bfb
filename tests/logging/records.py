"""Sample records for every topic, shared by the logging tests and the child process."""

from __future__ import annotations

import math
from typing import Any

BACKBONES = [f"s{s}b{b}" for s in (1, 2, 3) for b in (1, 2, 3)]
PSI_NAMES = ["theta1L", "delta1", "theta2L", "delta2", "theta3L", "delta3"]


def cycle(i: int, stamp_ns: int) -> dict[str, dict[str, Any]]:
    """One 1 kHz cycle's records, values varying with ``i`` like a real run."""
    s = math.sin(i * 1e-3)
    return {
        "/loadcell/raw": {
            "seq": i & 0xFFFFFFFF,
            "counts": [(32768 + 37 * k + (i * 7919 + k * 104729) % 200) & 0xFFFF for k in range(9)],
            "status": [0] * 8 + [i % 2],
        },
        "/backbone/state": {
            "name": BACKBONES,
            "position": [1e-3 * s * (k + 1) for k in range(9)],
            "effort": [2.0 + 0.1 * k + 0.01 * math.cos(i + k) for k in range(9)],
        },
        "/robot/configuration": {
            "name": PSI_NAMES,
            "psi_rad": [math.pi / 2 - 0.1 * s, 0.2, math.pi / 2 - 0.05, -0.3, math.pi / 2, 1.0 + s],
        },
        "/wrench/estimate": {
            "force_n": [0.01 * s, -0.02, 0.05 + 1e-4 * math.cos(i)],
            "torque_nm": [1e-4, -2e-4 * s, 3e-5],
        },
        "/wrench/estimate/quality": {
            "valid": i % 100 != 0,
            "condition": 40.0 + s,
            "force_bound_n": 0.012,
            "moment_bound_nm": 3e-4,
            "chi": 1.7 + 0.1 * s,
        },
        "/sim/truth/wrench": {"force_n": [0.0, 0.0, 0.049], "torque_nm": [0.0, 0.0, 0.0]},
        "/timing": {"arrival_ns": stamp_ns, "published_ns": stamp_ns + 45_000 + i % 13, "seq": i},
    }


EVENTS = [
    {"level": "info", "code": "run.start", "text": "recording started"},
    {"level": "warn", "code": "supervisor.gap", "text": "sample gap of 2"},
    {"level": "error", "code": "recording.stopped", "text": "disk full"},
]


def teleop_cycle(i: int) -> dict[str, dict[str, Any]]:
    """Records of the teleoperation topics (published every 100 cycles in the round trip)."""
    s = math.sin(i * 1e-3)
    counters = {
        name: (i * (k + 3)) % 997
        for k, name in enumerate(
            (
                "accepted",
                "malformed",
                "forged",
                "ended_session",
                "foreign_session",
                "replayed",
                "stale",
                "invalid",
                "feedback_sent",
                "refused_position",
                "refused_force",
                "refused_limits",
            )
        )
    }
    return {
        "/teleop/target": {
            "position_m": [0.01 * s, -0.002, 0.11],
            "orientation_wxyz": [math.cos(0.1 * s), math.sin(0.1 * s), 0.0, 0.0],
        },
        "/teleop/tip": {"position_m": [0.0101, -0.0021, 0.1099], "orientation_wxyz": [1, 0, 0, 0]},
        "/teleop/feedback": {"force_n": [0.1 * s, 0.0, -0.2], "torque_nm": [0.0, 1e-3, 0.0]},
        "/teleop/status": {
            "state": i % 5,
            "coupled": i % 2 == 0,
            "deadman": i % 3 == 0,
            "session": 0xFEDCBA9876543210,
            "command_seq": i,
            "command_age_ns": -1 if i == 0 else 1500 + i,
            **counters,
        },
    }


def scene_cycle(i: int) -> dict[str, dict[str, Any]]:
    """Records of the frame, 3D and raw CAN topics (published every 100 cycles)."""
    import numpy as np

    s = math.sin(i * 1e-3)
    c, sn = math.cos(0.2 * s), math.sin(0.2 * s)
    rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    return {
        "/tf": {
            "transforms": (
                (
                    "base",
                    "disk_1",
                    [0.0, 0.001 * s, 0.05],
                    [0.0, 0.0, math.sin(0.1), math.cos(0.1)],
                ),
                ("base", "wrench_point", [0.01, 0.0, 0.12], [0.0, 0.0, 0.0, 1.0]),
            )
        },
        "/tf_static": {"transforms": (("disk_3", "probe_tip", [0.0, 0.0, 0.025], [0, 0, 0, 1]),)},
        "/robot/markers": {
            "backbones": [np.array([[0.0, 0.0, 0.0], [0.0, 0.001 * s, 0.05], [0.01, 0.0, 0.12]])],
            "disk_positions": np.array([[0.0, 0.001 * s, 0.05], [0.01, 0.0, 0.12]]),
            "disk_rotations": np.stack([rot, np.eye(3)]),
            "disk_radius_m": 0.0045,
            "force_n": [0.01 * s, -0.02, 0.05],
        },
        "/loadcell/tare": {
            "mean_counts": [2048.5 + k for k in range(9)],
            "expected_n": [0.1 * s * k for k in range(9)],
            "tare_n": [0.01 * k - 0.03 for k in range(9)],
        },
        "/can/rx": {
            "id": 0x100,
            "is_rtr": False,
            "is_extended": False,
            "is_error": False,
            "dlc": 8,
            "data": bytes(range(i % 7, i % 7 + 8)),
            "frame_id": "can0",
        },
        "/can/tx": {
            "id": 0x1ABCDE0,
            "is_rtr": False,
            "is_extended": True,
            "is_error": False,
            "dlc": 2,
            "data": b"\x09\x08",
            "frame_id": "can0",
        },
    }
