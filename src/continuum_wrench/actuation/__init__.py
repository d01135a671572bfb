"""Device drivers: wire protocols (CAN + DBC via cantools, serial with COBS + CRC-16),
unit conversion, command limits and the async :class:`Backend` interface.

Knows nothing of estimation. Backends are chosen by URL with :func:`open_backend`
(``can://socketcan/can0``, ``can://virtual/<channel>``, ``serial:///dev/ttyACM0?baud=N``,
``sim://``, ``sim+serial://``); the protocol is documented in docs/protocol.md.
"""

from continuum_wrench.actuation.messages import (
    ActuatorFeedback,
    ActuatorSetpoints,
    ActuatorState,
    ActuatorStatus,
    ChannelStatus,
    Command,
    DeviceCommand,
    DeviceFault,
    DeviceHeartbeat,
    DeviceState,
    FaultCode,
    HostHeartbeat,
    LoadCellSample,
    Message,
)

__all__ = [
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
]
