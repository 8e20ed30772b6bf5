"""The 6-DOF controller (issue 24; docs/model-6dof.md, Sections 11-12), pure: a double loop
per axis (position -> force or torque demand -> allocation -> a current loop per coil) with
the paper's DFCF and TD on x (`SixDofController`, `SixDofEstimator`), the coil allocation
within the current limits and voltage headroom (`Allocator`, `AllocationTable`), and the
whole loop linearised about hover with its check (`SixDofClosedLoop`)."""

from msbs_controller.sixdof.allocation import (
    Allocation,
    AllocationTable,
    Allocator,
    box_least_squares,
)
from msbs_controller.sixdof.controller import (
    AXES,
    SIXDOF_CONTROLLER_TABLE,
    AxisLoop,
    SixDofCommand,
    SixDofController,
    SixDofControllerSettings,
)
from msbs_controller.sixdof.estimation import AxisTd, SixDofEstimator
from msbs_controller.sixdof.params import SIXDOF_CONTROL_PARAMS, SIXDOF_ESTIMATE_AXES
from msbs_controller.sixdof.stability import SixDofClosedLoop

__all__ = [
    "AXES",
    "SIXDOF_CONTROLLER_TABLE",
    "SIXDOF_CONTROL_PARAMS",
    "SIXDOF_ESTIMATE_AXES",
    "Allocation",
    "AllocationTable",
    "Allocator",
    "AxisLoop",
    "AxisTd",
    "SixDofClosedLoop",
    "SixDofCommand",
    "SixDofController",
    "SixDofControllerSettings",
    "SixDofEstimator",
    "box_least_squares",
]
