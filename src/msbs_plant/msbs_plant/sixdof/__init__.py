"""The rod suspended in six degrees of freedom by the seed's ten coils (docs/model-6dof.md).

Pure (numpy, scipy, msbs_core), built from `SixDofSettings` (SIXDOF_TABLE): the coil layout
(`coil_set` -> `CoilSet`), each coil's off-axis field (`loop_field`, `coil_fields`), the
magnetic-charge rod's wrench per ampere K(pose) (`WrenchModel`), the layout's conditioning
and authority (`layout_report`, `check_layout`), the attitude conventions (`pose`) and the
rigid body with ten RL coils (`SixDofPlant`). Roll is free: no field torques it.
"""

from msbs_plant.sixdof.coils import COIL_NAMES, COILS, CoilSet, coil_set
from msbs_plant.sixdof.field import coil_fields, loop_field, on_axis_field
from msbs_plant.sixdof.params import SIXDOF_PARAMS, SIXDOF_TABLE, SixDofSettings
from msbs_plant.sixdof.pose import angles_from_axis, axis_from_angles, quat_from_angles
from msbs_plant.sixdof.rigid_body import SixDofPlant, inertia
from msbs_plant.sixdof.wrench import (
    LayoutReport,
    WrenchModel,
    check_layout,
    layout_report,
    pole_strength,
    volume_poses,
)

__all__ = [
    "COILS",
    "COIL_NAMES",
    "SIXDOF_PARAMS",
    "SIXDOF_TABLE",
    "CoilSet",
    "LayoutReport",
    "SixDofPlant",
    "SixDofSettings",
    "WrenchModel",
    "angles_from_axis",
    "axis_from_angles",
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
