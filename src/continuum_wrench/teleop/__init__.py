"""Teleoperation (DESIGN.md): the master link, the safety supervisor and the controller.

- :mod:`~continuum_wrench.teleop.protocol`: the datagram format (docs/teleop.md), HMAC-SHA256
  tags, the pre-shared key file.
- :mod:`~continuum_wrench.teleop.link`: the robot's UDP endpoint; sessions, replay, staleness
  and drop counts.
- :mod:`~continuum_wrench.teleop.safety`: the supervisor's state machine as data and its rules.
- :mod:`~continuum_wrench.teleop.controller`: the per-cycle controller (``daq.control`` hook):
  clutch-based relative pose or twist, damped least squares on J_nx, limits, force feedback.
- :mod:`~continuum_wrench.teleop.client`, :mod:`~continuum_wrench.teleop.master`,
  :mod:`~continuum_wrench.teleop.script`: the Python master and the reference master.
- :mod:`~continuum_wrench.teleop.runner`: ``continuum-wrench teleop``.
"""

from continuum_wrench.teleop.client import MasterClient
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.controller import TeleopController
from continuum_wrench.teleop.link import LinkReceiver, MasterLink
from continuum_wrench.teleop.protocol import load_key, write_key
from continuum_wrench.teleop.safety import Event, State, next_state
from continuum_wrench.teleop.script import MasterScript

__all__ = [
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
]
