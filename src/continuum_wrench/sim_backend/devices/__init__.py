"""Simulated devices: a CAN node set on a python-can bus (``socketpair`` when the board
runs in its own process, the default; ``virtual`` in this one) and a serial board behind a
real pseudo-terminal, both driven by one :class:`DeviceModel` (actuators with velocity /
acceleration limits, backlash, following-error fault and host-heartbeat watchdog; 12-bit
load cells with noise, gain/offset errors, drift and saturation) and a :class:`Plant` that
maps actuator positions to backbone forces.
"""

from continuum_wrench.sim_backend.devices.faults import FaultPlan
from continuum_wrench.sim_backend.devices.model import DeviceConfig, DeviceModel
from continuum_wrench.sim_backend.devices.protocol import Plant, PlantFactory, default_plant_factory

__all__ = [
    "DeviceConfig",
    "DeviceModel",
    "FaultPlan",
    "Plant",
    "PlantFactory",
    "default_plant_factory",
]
