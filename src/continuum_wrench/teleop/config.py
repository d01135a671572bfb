"""Teleoperation settings as data: a TOML file with a schema (docs/teleop.md has the example).

Four tables, every key optional, units in the key names, unknown keys rejected by name::

    [link]      listen address, staleness and session rules of the master link
    [motion]    scaling, master-to-base rotation, damped least squares, speed limits
    [safety]    command timeout, command ranges, backbone force limits
    [feedback]  force-feedback scaling, low-pass, clamp, rate
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from continuum_wrench import schema
from continuum_wrench.errors import BadValueError

__all__ = [
    "FeedbackConfig",
    "LinkConfig",
    "MotionConfig",
    "SafetyConfig",
    "TeleopConfig",
    "parse_address",
]

DEFAULT_PORT = 47010


def parse_address(text: str, what: str = "address") -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); BadValueError naming ``what`` otherwise."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise BadValueError(f"{what} {text!r} must be HOST:PORT, e.g. 127.0.0.1:{DEFAULT_PORT}")
    try:
        p = int(port)
    except ValueError:
        raise BadValueError(f"{what} {text!r}: port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise BadValueError(f"{what} {text!r}: port {p} outside 0..65535")
    return host.strip("[]"), p


@dataclass(frozen=True)
class LinkConfig:
    """The master link (docs/teleop.md, "Sessions, replay and staleness")."""

    listen: str = f"127.0.0.1:{DEFAULT_PORT}"
    staleness_limit_s: float = 0.050  # age of a datagram beyond the session's best delay
    session_clock_tolerance_s: float = 1.0  # |receiver - sender| CLOCK_REALTIME at start
    clock_drift_ppm: float = 200.0  # allowed drift of the two clocks during a session
    link_timeout_s: float = 0.5  # no valid datagram this long: link lost, session ended
    log_interval_s: float = 1.0  # at most one drop report per category per interval


@dataclass(frozen=True)
class MotionConfig:
    """Master motion -> tip motion -> configuration rates (damped least squares)."""

    position_scale: float = 0.5  # tip displacement per master displacement
    rotation_scale: float = 0.5  # tip rotation angle per master rotation angle
    master_rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # xyz Euler, master->{b1}
    orientation_weight_m_per_rad: float = 0.005  # task weight of orientation vs position
    gain_per_s: float = 60.0  # proportional gain on the pose error
    max_tip_speed_m_s: float = 0.02
    max_tip_rate_rad_s: float = 1.0
    damping_m: float = 2.0e-3  # DLS damping at the singularity (Nakamura / Maciejewski)
    singular_threshold_m: float = 5.0e-3  # damping grows below this singular value
    min_bend_deg: float = 0.05  # J_nx evaluated at least this bent (delta columns vanish)
    bend_margin_deg: float = 2.0  # stay this far inside each segment's bend limit
    position_margin_m: float = 2.0e-4  # stay this far inside each actuator's window
    limit_margin: float = 0.8  # fraction of the actuator velocity/acceleration limits used
    max_lead_m: float = 0.005  # twist mode: target at most this far ahead of the tip
    control_rate_hz: float = 0.0  # motion updates; 0: the link's setpoint rate (250 Hz)

    def master_rotation(self) -> np.ndarray:
        """Rotation matrix of the master frame in {b1} (Rz Ry Rx of the Euler angles)."""
        ax, ay, az = (math.radians(a) for a in self.master_rotation_deg)
        cx, sx, cy, sy, cz, sz = (
            math.cos(ax),
            math.sin(ax),
            math.cos(ay),
            math.sin(ay),
            math.cos(az),
            math.sin(az),
        )
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        return rz @ ry @ rx


@dataclass(frozen=True)
class SafetyConfig:
    """The safety supervisor's thresholds (teleop.safety)."""

    command_timeout_s: float = 0.020  # no fresh valid command this long: hold
    max_master_position_m: float = 2.0  # |position| of a POSE command
    max_master_speed_m_s: float = 1.0  # |linear velocity| of a TWIST command
    max_master_rate_rad_s: float = 20.0  # |angular velocity| of a TWIST command
    quaternion_tolerance: float = 0.05  # | |q| - 1 | of a POSE command
    force_soft_limit_n: float = 8.5  # |tau_i| above: refuse steps that increase it
    force_hard_limit_n: float = 9.8  # |tau_i| above for hard_limit_samples: fault (cells: 10.2)
    hard_limit_samples: int = 3


@dataclass(frozen=True)
class FeedbackConfig:
    """Force feedback to the master (the wrench ON the robot, mapped to the master frame)."""

    force_scale: float = 1.0
    torque_scale: float = 1.0
    cutoff_hz: float = 30.0  # first-order low-pass
    max_force_n: float = 4.0  # clamp of |F| sent
    max_torque_nm: float = 0.2  # clamp of |M| sent
    rate_hz: float = 0.0  # 0: every cycle
    hold_on_invalid_estimate: bool = True  # coupled motion counts as force-fed (daq.control)
    #: at each engage (ARMED -> ENGAGED, a deadman press) the wrench estimated at rest just
    #: before it reads zero, as an F/T sensor is tared; 0 disables the tare
    tare_window_s: float = 0.1


@dataclass(frozen=True)
class TeleopConfig:
    link: LinkConfig = field(default_factory=LinkConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)

    @classmethod
    def from_toml(cls, path: str | Path) -> TeleopConfig:
        """Read a teleop TOML file (docs/teleop.md)."""
        return cls.from_mapping(schema.load_toml(path, "teleop config"), str(path))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "teleop config") -> TeleopConfig:
        """From parsed TOML; unknown tables/keys and bad values are rejected by name."""
        schema.check_keys(data, source, (), ("link", "motion", "safety", "feedback"))
        return cls(
            link=_link(data.get("link", {}), f"{source} [link]"),
            motion=_motion(data.get("motion", {}), f"{source} [motion]"),
            safety=_safety(data.get("safety", {}), f"{source} [safety]"),
            feedback=_feedback(data.get("feedback", {}), f"{source} [feedback]"),
        )


def _numbers(
    table: Mapping[str, Any], where: str, defaults: Any, ranges: Mapping[str, tuple[float, float]]
) -> dict[str, float]:
    out = {}
    for key, (lo, hi) in ranges.items():
        out[key] = schema.number(table, key, where, default=getattr(defaults, key), lo=lo, hi=hi)
    return out


def _link(t: Mapping[str, Any], where: str) -> LinkConfig:
    d = LinkConfig()
    ranges = {
        "staleness_limit_s": (1e-4, 10.0),
        "session_clock_tolerance_s": (1e-3, 3600.0),
        "clock_drift_ppm": (0.0, 1e4),
        "link_timeout_s": (1e-3, 60.0),
        "log_interval_s": (0.0, 3600.0),
    }
    schema.check_keys(t, where, (), ("listen", *ranges))
    listen = schema.string(t, "listen", where, d.listen)
    parse_address(listen, f"{where}.listen")
    return LinkConfig(listen=listen, **_numbers(t, where, d, ranges))


def _motion(t: Mapping[str, Any], where: str) -> MotionConfig:
    d = MotionConfig()
    ranges = {
        "position_scale": (0.0, 100.0),
        "rotation_scale": (0.0, 100.0),
        "orientation_weight_m_per_rad": (0.0, 1.0),
        "gain_per_s": (0.1, 1000.0),
        "max_tip_speed_m_s": (1e-6, 1.0),
        "max_tip_rate_rad_s": (1e-6, 100.0),
        "damping_m": (1e-9, 1.0),
        "singular_threshold_m": (1e-9, 1.0),
        "min_bend_deg": (1e-6, 10.0),
        "bend_margin_deg": (0.0, 45.0),
        "position_margin_m": (0.0, 0.01),
        "limit_margin": (0.05, 1.0),
        "max_lead_m": (1e-6, 1.0),
        "control_rate_hz": (0.0, 1e5),
    }
    schema.check_keys(t, where, (), ("master_rotation_deg", *ranges))
    rot = schema.vector(t, "master_rotation_deg", where, 3, d.master_rotation_deg)
    return MotionConfig(master_rotation_deg=rot, **_numbers(t, where, d, ranges))  # type: ignore[arg-type]


def _safety(t: Mapping[str, Any], where: str) -> SafetyConfig:
    d = SafetyConfig()
    ranges = {
        "command_timeout_s": (1e-4, 10.0),
        "max_master_position_m": (1e-3, 100.0),
        "max_master_speed_m_s": (1e-4, 100.0),
        "max_master_rate_rad_s": (1e-4, 1000.0),
        "quaternion_tolerance": (1e-6, 0.5),
        "force_soft_limit_n": (0.0, 1e3),
        "force_hard_limit_n": (0.0, 1e3),
    }
    schema.check_keys(t, where, (), ("hard_limit_samples", *ranges))
    vals = _numbers(t, where, d, ranges)
    n = schema.number(t, "hard_limit_samples", where, default=d.hard_limit_samples, lo=1, hi=1e4)
    if n != int(n):
        raise BadValueError(f"{where}.hard_limit_samples must be a whole number, got {n:g}")
    if vals["force_soft_limit_n"] > vals["force_hard_limit_n"]:
        raise BadValueError(
            f"{where}: force_soft_limit_n = {vals['force_soft_limit_n']:g} must not exceed "
            f"force_hard_limit_n = {vals['force_hard_limit_n']:g}"
        )
    return SafetyConfig(hard_limit_samples=int(n), **vals)


def _feedback(t: Mapping[str, Any], where: str) -> FeedbackConfig:
    d = FeedbackConfig()
    ranges = {
        "force_scale": (-100.0, 100.0),
        "torque_scale": (-100.0, 100.0),
        "cutoff_hz": (1e-3, 1e5),
        "max_force_n": (0.0, 1e3),
        "max_torque_nm": (0.0, 1e3),
        "rate_hz": (0.0, 1e5),
        "tare_window_s": (0.0, 60.0),
    }
    schema.check_keys(t, where, (), ("hold_on_invalid_estimate", *ranges))
    hold = schema.boolean(t, "hold_on_invalid_estimate", where, d.hold_on_invalid_estimate)
    return FeedbackConfig(hold_on_invalid_estimate=hold, **_numbers(t, where, d, ranges))
