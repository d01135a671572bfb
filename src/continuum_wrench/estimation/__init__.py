"""Pure estimation math (Xu & Simaan, IEEE T-RO 26(3), 2010): kinematics, statics, the
wrench estimate and the performance index. numpy/scipy only; no clock, no devices.

    from continuum_wrench.estimation import RobotModel
    model = RobotModel.reference()
    result = model.estimate_wrench(psi, tau)
"""

from continuum_wrench.estimation.model import RobotModel, Segment
from continuum_wrench.estimation.statics import EstimateResult

__all__ = ["EstimateResult", "RobotModel", "Segment"]
