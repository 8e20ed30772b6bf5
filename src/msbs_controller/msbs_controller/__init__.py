"""DFCF position controller of the MSBS axial axis, and its node `dfcf_controller`.

The pure cores, usable without ROS: `DfcfController` (the double loop of Eq. 16 with the
compensation of Eq. 25) built from `ControllerSettings` (holding `Gains`), `DoubleLoop`,
the `OracleEstimator`, and `ClosedLoop`: the whole loop linearised at the target
(`jacobian()`, `spectral_radius()`, `frequency_response()`).
"""

from msbs_controller.dfcf import Command, ControllerSettings, DfcfController, ExcitationSettings
from msbs_controller.double_loop import DoubleLoop, Gains
from msbs_controller.oracle import OracleEstimator
from msbs_controller.params import CONTROLLER_MODES, CONTROLLER_PARAMS
from msbs_controller.stability import ClosedLoop

__all__ = [
    "CONTROLLER_MODES",
    "CONTROLLER_PARAMS",
    "ClosedLoop",
    "Command",
    "ControllerSettings",
    "DfcfController",
    "DoubleLoop",
    "ExcitationSettings",
    "Gains",
    "OracleEstimator",
]
