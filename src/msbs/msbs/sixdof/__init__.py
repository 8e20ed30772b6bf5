"""The 6-DOF system (issue 24; docs/model-6dof.md): the rod held in six degrees of freedom
by the seed's ten coils.

Pure (numpy, scipy, msbs), built from `SixDofSettings` (SIXDOF_TABLE): the coil layout
(`coil_set` -> `CoilSet`), each coil's off-axis field (`loop_field`, `coil_fields`), the
magnetic-charge rod's wrench per ampere K(pose) (`WrenchModel`), the layout's conditioning
and authority (`layout_report`, `check_layout`), the attitude conventions (`pose`) and the
rigid body with ten RL coils (`SixDofPlant`). Roll is free: no field torques it.
The controller: a double loop per axis with the paper's DFCF and TD on x
(`SixDofController`, `SixDofEstimator`), the coil allocation (`Allocator`), the whole loop
about hover (`SixDofClosedLoop`), and the offline loop (`simulator`).
"""

from msbs.sixdof.allocation import (
    Allocation,
    AllocationTable,
    Allocator,
    box_least_squares,
)
from msbs.sixdof.coils import COIL_NAMES, COILS, CoilSet, coil_set
from msbs.sixdof.control_params import SIXDOF_CONTROL_PARAMS, SIXDOF_ESTIMATE_AXES
from msbs.sixdof.controller import (
    AXES,
    SIXDOF_CONTROLLER_TABLE,
    AxisLoop,
    SixDofCommand,
    SixDofController,
    SixDofControllerSettings,
)
from msbs.sixdof.estimation import AxisTd, SixDofEstimator
from msbs.sixdof.field import coil_fields, loop_field, on_axis_field
from msbs.sixdof.params import SIXDOF_PARAMS, SIXDOF_TABLE, SixDofSettings
from msbs.sixdof.pose import angles_from_axis, axis_from_angles, quat_from_angles
from msbs.sixdof.rigid_body import SixDofPlant, inertia
from msbs.sixdof.stability import SixDofClosedLoop
from msbs.sixdof.wrench import (
    LayoutReport,
    WrenchModel,
    check_layout,
    layout_report,
    pole_strength,
    volume_poses,
)

__all__ = [
    "AXES",
    "COILS",
    "COIL_NAMES",
    "SIXDOF_CONTROLLER_TABLE",
    "SIXDOF_CONTROL_PARAMS",
    "SIXDOF_ESTIMATE_AXES",
    "SIXDOF_PARAMS",
    "SIXDOF_TABLE",
    "Allocation",
    "AllocationTable",
    "Allocator",
    "AxisLoop",
    "AxisTd",
    "CoilSet",
    "LayoutReport",
    "SixDofClosedLoop",
    "SixDofCommand",
    "SixDofController",
    "SixDofControllerSettings",
    "SixDofEstimator",
    "SixDofPlant",
    "SixDofSettings",
    "WrenchModel",
    "angles_from_axis",
    "axis_from_angles",
    "box_least_squares",
    "check_layout",
    "coil_fields",
    "coil_set",
    "inertia",
    "layout_report",
    "loop_field",
    "on_axis_field",
    "pole_strength",
    "quat_from_angles",
    "volume_poses",
]
