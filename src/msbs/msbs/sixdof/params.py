"""Parameters of the six-degree-of-freedom model (docs/model-6dof.md, Sections 2 and 7).

The seed gives the x coils (PLANT_PARAMS: coils 0 and 9, unchanged) and only the numbering
of the other eight, so the lateral layout here is an **assumption** (docs Section 2): four
coils at the rod's head station and four at its tail station, one above, below, left and
right of the rod at each, all facing the rod's axis. The stations sit at the rod's two
poles when it hovers at the gap's middle (x = d / 2 +- l1 / 2), so each lateral coil acts
mostly on the pole in front of it. Every value below is a default behind a parameter.

Lateral circuits: the air-core estimate L = mu0 N^2 a (ln(8 a / b) - 2) gives the x coils'
48 mH (paper-sim) and 10 mH (rig) with a winding radius b = 10.2 mm in both presets; the
same b (WINDING_RADIUS) gives the lateral coils' inductance, and their resistance is the x
coils' 0.5 ohm scaled by the wire length N a (msbs.sixdof.coils checks both).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from msbs.params import PLANT_PARAMS, ParamTable, Settings, spec
from msbs.plant.force import PlantModel

__all__ = ["SIXDOF_PARAMS", "SIXDOF_TABLE", "SixDofSettings"]

SIXDOF_PARAMS = ParamTable(
    (
        spec(
            "head_coils_x",
            "m",
            {"paper-sim": 0.168, "rig": 0.204},
            0.0,
            5.0,
            "x of the head station, coils 1-4 (the head pole at hover: d/2 + l1/2)",
        ),
        spec(
            "tail_coils_x",
            "m",
            {"paper-sim": 0.072, "rig": 0.108},
            0.0,
            5.0,
            "x of the tail station, coils 5-8 (the tail pole at hover: d/2 - l1/2)",
        ),
        spec(
            "lateral_offset",
            "m",
            0.06,
            0.005,
            1.0,
            "distance of each lateral coil's centre from the x axis (coils 1-8, facing it)",
        ),
        spec("lateral_radius", "m", 0.03, 1e-3, 1.0, "equivalent radius of coils 1-8"),
        spec("lateral_turns", "", {"paper-sim": 250, "rig": 252}, 1, 10000, "turns of coils 1-8"),
        spec(
            "lateral_inductance",
            "H",
            {"paper-sim": 0.00273, "rig": 0.00277},
            1e-6,
            10.0,
            "inductance of coils 1-8 (air-core estimate, winding radius 10.2 mm as the x coils)",
        ),
        spec(
            "lateral_resistance",
            "ohm",
            {"paper-sim": 0.075, "rig": 0.231},
            1e-4,
            100.0,
            "resistance of coils 1-8 (the x coils' 0.5 ohm scaled by turns x radius)",
        ),
        spec(
            "lateral_i_max",
            "A",
            50.0,
            0.1,
            500.0,
            "current limit of coils 1-8 |I| <= lateral_i_max (each behind its own chopper)",
        ),
        spec("gravity", "m/s^2", 9.81, 0.0, 100.0, "gravity, along -z"),
        # Still air on a spinning cylinder (Couette flow, tau = 4 pi mu a1^2 l1 w, mu =
        # 1.8e-5 Pa s): the one passive roll damping the model has (docs Section 5).
        spec(
            "roll_damping",
            "N m s/rad",
            5.4e-10,
            0.0,
            1.0,
            "viscous damping of the rod's roll rate (no field torques roll: it is left free)",
        ),
        spec(
            "lateral_stop",
            "m",
            0.02,
            1e-3,
            1.0,
            "the rod rests on a stop once its centre is this far from the x axis",
        ),
        spec(
            "volume_axial",
            "m",
            0.01,
            0.0,
            1.0,
            "working volume: +- this along x about the stations' midpoint",
        ),
        spec("volume_lateral", "m", 0.005, 0.0, 1.0, "working volume: +- this along y and z"),
        spec("volume_angle", "rad", 0.05, 0.0, 1.0, "working volume: +- this in pitch and yaw"),
        spec(
            "condition_max",
            "",
            10.0,
            1.0,
            1e6,
            "a layout whose scaled cond(K) exceeds this anywhere in the working volume is "
            "refused (msbs.sixdof.wrench.check_layout)",
        ),
    )
)

# Everything the 6-DOF plant reads: the x-axis plant's parameters (rod, x coils, their
# circuit, supply, integrator) and the new ones, each defined once.
SIXDOF_TABLE = ParamTable.union(PLANT_PARAMS, SIXDOF_PARAMS)


@dataclass(frozen=True, slots=True)
class SixDofSettings(Settings):
    """The 6-DOF plant's physics (SIXDOF_TABLE: units, defaults and ranges there): the rod
    and x coils (``model``, as the x-axis plant's), the x coils' circuit, the lateral
    layout and circuits, gravity, roll damping, stops and the working volume.

    ``SixDofSettings.from_table("rig", {"lateral_offset": 0.07})`` builds one. The x-axis
    ``coil_mode`` is not used here: every coil has its own current."""

    TABLE: ClassVar[ParamTable] = SIXDOF_TABLE
    model: PlantModel
    control_period: float
    inductance: float
    resistance: float
    u_max: float
    i_max: float
    x0: float
    substeps: int
    head_coils_x: float
    tail_coils_x: float
    lateral_offset: float
    lateral_radius: float
    lateral_turns: int
    lateral_inductance: float
    lateral_resistance: float
    lateral_i_max: float
    gravity: float
    roll_damping: float
    lateral_stop: float
    volume_axial: float
    volume_lateral: float
    volume_angle: float
    condition_max: float
