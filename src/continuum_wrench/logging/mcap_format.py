"""What a recording file says about itself: the metadata record, the attachments, limits.

Shared by the recorder (:mod:`continuum_wrench.logging.recorder`) and the reader
(:mod:`continuum_wrench.logging.reader`): everything needed to replay a file travels in it,
robot configuration and calibration TOML as attachments, software version and run
parameters as metadata.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from continuum_wrench.errors import BadRecordError

__all__ = [
    "CALIBRATION_ATTACHMENT",
    "FORMAT_TAG",
    "MAX_CHUNK_SIZE",
    "METADATA_NAME",
    "ROBOT_CONFIG_ATTACHMENT",
    "RecordingInfo",
    "channel_metadata",
    "offered_qos_profiles",
]

#: Name of the MCAP metadata record this package writes.
METADATA_NAME = "continuum_wrench"
#: Format tag in that metadata record (bump when the topic table changes incompatibly).
FORMAT_TAG = "continuum-wrench-mcap/1"
ROBOT_CONFIG_ATTACHMENT = "robot.toml"
CALIBRATION_ATTACHMENT = "calibration.toml"
MAX_CHUNK_SIZE = 256 * 1024


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("continuum-wrench")
    except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
        return "0.0.0+unknown"


@dataclass(frozen=True)
class RecordingInfo:
    """What a file must carry so that it alone is enough to replay it."""

    robot_config_toml: str = ""
    calibration_toml: str = ""
    software_version: str = field(default_factory=_software_version)
    run_params: Mapping[str, Any] = field(default_factory=dict)

    def metadata_record(self, started_wall_ns: int) -> dict[str, str]:
        try:
            params = json.dumps(dict(self.run_params), sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise BadRecordError(f"run_params must be JSON serialisable: {exc}") from exc
        return {
            "format": FORMAT_TAG,
            "software_version": self.software_version,
            "run_params_json": params,
            "started_wall_ns": str(started_wall_ns),
        }


_INFINITE = "\n    sec: 9223372036\n    nsec: 854775807"


def offered_qos_profiles(latched: bool = False) -> str:
    """The ``offered_qos_profiles`` channel metadata rosbag2 writes (YAML list of one QoS
    profile, named values as rosbag2 since Jazzy writes them): reliable, keep last 10,
    volatile; transient_local (keep last 1) for a latched topic such as ``/tf_static``."""
    durability, depth = ("transient_local", 1) if latched else ("volatile", 10)
    return (
        f"- history: keep_last\n  depth: {depth}\n  reliability: reliable\n"
        f"  durability: {durability}\n  deadline:{_INFINITE}\n  lifespan:{_INFINITE}\n"
        f"  liveliness: automatic\n  liveliness_lease_duration:{_INFINITE}\n"
        "  avoid_ros_namespace_conventions: false"
    )


def channel_metadata(topic_class: Any) -> dict[str, str]:
    """The channel metadata of a recorded topic (its record class): ``offered_qos_profiles``."""
    latched = bool(getattr(topic_class, "latched", False))  # the topic class says (TfStatic)
    return {"offered_qos_profiles": offered_qos_profiles(latched)}
