"""The position controllers, pure: `DfcfController` (the double loop of Eq. 16 with the
compensation of Eq. 25) built from `ControllerSettings` (holding `Gains`), `DoubleLoop`,
and the `OracleEstimator` (the true disturbance, an offline bound). The node over them is
in msbs_controller.
"""

from msbs.control.dfcf import Command, ControllerSettings, DfcfController, ExcitationSettings
from msbs.control.double_loop import DoubleLoop, Gains
from msbs.control.oracle import OracleEstimator
from msbs.control.params import CONTROLLER_MODES, CONTROLLER_PARAMS, CONTROLLERS, ControllerMode

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_MODES",
    "CONTROLLER_PARAMS",
    "Command",
    "ControllerMode",
    "ControllerSettings",
    "DfcfController",
    "DoubleLoop",
    "ExcitationSettings",
    "Gains",
    "OracleEstimator",
]
