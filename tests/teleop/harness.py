"""A clock-free harness for the teleop controller: ideal actuators, a synthetic loop.

Each :meth:`Harness.cycle` is one 1 kHz sample: the controller sees the positions the
actuators reached (the last setpoint, an ideal servo), the backbone forces ``forces`` (a
callable of the positions, default zero) and the estimate of the real Estimator. Commands
go through the real LinkReceiver with explicit receive times, so every reaction is counted
in cycles, never in wall-clock time.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from continuum_wrench.actuation.limits import CommandLimits, MotionState, check_setpoints
from continuum_wrench.daq.control import ControlInput, ControlOutput
from continuum_wrench.daq.pipeline import Estimator
from continuum_wrench.estimation import RobotModel
from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.controller import TeleopController
from continuum_wrench.teleop.link import LinkReceiver
from continuum_wrench.teleop.protocol import Buttons, Mode, encode_command

KEY = bytes(range(32))
PERIOD_NS = 1_000_000
PSI0_DEG = [70.0, -45.0, 60.0, 0.0, 50.0, 150.0]
MODEL = RobotModel.reference()
LIMITS = CommandLimits.symmetric(9)
ADDR = ("127.0.0.1", 50000)


class Harness:
    def __init__(
        self,
        config: TeleopConfig | None = None,
        psi0_deg: list[float] | None = None,
        forces: Callable[[np.ndarray], np.ndarray] | None = None,
        valid: Callable[[], bool] | None = None,
        limits: CommandLimits = LIMITS,
    ) -> None:
        self.cfg = config or TeleopConfig()
        self.limits = limits
        self.rx = LinkReceiver(KEY, self.cfg.link, self.cfg.safety)
        self.sent: list[tuple[bytes, object]] = []
        self.ctl = TeleopController(
            MODEL,
            limits,
            KEY,
            self.rx,
            lambda d, a: self.sent.append((d, a)),
            self.cfg,
            realtime_ns=lambda: self.now,
        )
        self.est = Estimator(MODEL)
        self.q = MODEL.joint_values(np.radians(psi0_deg or PSI0_DEG))
        self.forces = forces or (lambda q: np.zeros(9))
        self.valid = valid
        self.k = 0
        self.now = 10 * 10**9
        self.session = 0x1234
        self.seq = 0
        self.outs: list[ControlOutput] = []
        self.setpoints: list[tuple[int, np.ndarray]] = []
        self.holding = False
        self.enabled = True

    # ------------------------------------------------------------------ master side
    def command(self, values, deadman=True, clutch=False, mode=Mode.POSE, session=None, seq=None):
        """Deliver one command now; returns the receiver's verdict."""
        if seq is None:
            self.seq += 1
            seq = self.seq
        buttons = (Buttons.DEADMAN if deadman else 0) | (Buttons.CLUTCH if clutch else 0)
        data = encode_command(
            KEY, session or self.session, seq, self.now, mode, buttons, list(values)
        )
        return self.rx.receive(data, ADDR, self.now, self.now)

    def pose(self, p=(0.0, 0.0, 0.0), deadman=True, **kw):
        return self.command([*p, 1.0, 0.0, 0.0, 0.0], deadman=deadman, **kw)

    # ------------------------------------------------------------------ the loop
    def cycle(self) -> ControlOutput:
        tau = np.asarray(self.forces(self.q), dtype=float)
        est = self.est(self.q, tau)
        if self.valid is not None and not self.valid():
            from dataclasses import replace

            est = replace(est, valid=False)
        inp = ControlInput(
            self.now, self.now, self.k % 65536, self.q.copy(), tau, est, self.holding, self.enabled
        )
        out = self.ctl.step(inp)
        self.outs.append(out)
        if out.setpoints_m is not None and self.enabled and not self.holding:
            self.q = np.asarray(out.setpoints_m, dtype=float).copy()
            self.setpoints.append((self.now, self.q.copy()))
        self.k += 1
        self.now += PERIOD_NS
        return out

    def run(self, n: int, master: Callable[[int], object] | None = None) -> list[ControlOutput]:
        """n cycles; ``master(i)`` (if given) is called before each one."""
        out = []
        for i in range(n):
            if master is not None:
                master(i)
            out.append(self.cycle())
        return out

    def engage(self, p=(0.0, 0.0, 0.0)) -> None:
        """Local enable, deadman released then pressed: ENGAGED."""
        self.ctl.enable()
        self.pose(p, deadman=False)
        self.cycle()
        self.pose(p, deadman=True)
        self.cycle()

    def tip(self) -> np.ndarray:
        return MODEL.tip_pose(self.est(self.q, np.zeros(9)).psi)[1]

    def codes(self) -> list[str]:
        return [code for out in self.outs for _lvl, code, _t in out.events]


def assert_within_limits(setpoints: list[tuple[int, np.ndarray]], limits=LIMITS) -> None:
    """Every consecutive pair of setpoints passes actuation.limits.check_setpoints."""
    prev = None
    t_prev = None
    for t, q in setpoints:
        if prev is None:
            prev = check_setpoints(limits, q)
        else:
            prev = check_setpoints(limits, q, prev, (t - t_prev) * 1e-9)
        t_prev = t
    assert isinstance(prev, MotionState | None)
