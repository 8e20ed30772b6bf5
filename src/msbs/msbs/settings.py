"""The whole loop's settings: one table of every loop parameter and one typed object.

The loop of the paper (Fig. 3) is the plant (Eqs. 10-14), its two sensors, the external
disturbance f_d, the disturbance estimator (Eqs. 19-24, or the LESO) and the double loop
with DFCF (Eqs. 16, 25). Each part owns its ParamTable and its typed, frozen Settings
(msbs.params.Settings); this module composes them, so "every loop parameter" is defined
here once and nowhere else:

- `PLANT_SIDE_TABLE`: what the plant side of the loop takes (the plant, the sensors and
  the disturbance): the offline plant, plant_sim and the emulated rig;
- `LOOP_TABLE`: every loop parameter, the plant side's and the estimator's and the
  controller's (what `msbs sim` resolves, `msbs.loop.simulator.ALL_PARAMS`);
- `NODE_TABLES`: which block of values each loop node holds and reports (the whole-loop
  check's roles, msbs.loop.check);
- `PlantSideSettings` and `LoopSettings`: the typed objects made of the parts' Settings,
  built like every Settings with ``from_table(preset, overrides)`` or ``from_values``:

      loop = LoopSettings.from_table("paper-sim", {"compensation": "voltage"})
      loop.controller.gains.k_p, loop.plant.u_max, loop.estimator.estimator

A parameter two parts share (``control_period``, ``u_max``, the plant model) is one spec
(the tables hold the same ParamSpec object), so it has one value in one object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from msbs.control.dfcf import ControllerSettings
from msbs.control.params import CONTROLLER_PARAMS
from msbs.estimation.estimators import EstimatorSettings
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.params import (
    DISTURBANCE_PARAMS,
    PLANT_PARAMS,
    SENSOR_PARAMS,
    ParamTable,
    Settings,
)
from msbs.plant.disturbance import DisturbanceSettings
from msbs.plant.model import PlantSettings
from msbs.plant.sensors import CcdSettings, CurrentSensorSettings

__all__ = [
    "LOOP_TABLE",
    "NODE_TABLES",
    "PLANT_SIDE_TABLE",
    "LoopSettings",
    "PlantSideSettings",
]

# In this order (plant, sensors, disturbance, estimator, controller): the order of the
# values `msbs sim` resolves and reports, which its JSON output keeps.
PLANT_SIDE_TABLE = ParamTable.union(PLANT_PARAMS, SENSOR_PARAMS, DISTURBANCE_PARAMS)
LOOP_TABLE = ParamTable.union(PLANT_SIDE_TABLE, ESTIMATOR_PARAMS, CONTROLLER_PARAMS)

# The loop's nodes (their ROS names) and the values each holds and reports
# (msbs_graph.loop_values): a node's model of the plant may differ from the plant's own.
NODE_TABLES: dict[str, ParamTable] = {
    "plant": PLANT_PARAMS,
    "disturbance_estimator": ESTIMATOR_PARAMS,
    "controller": CONTROLLER_PARAMS,
}


@dataclass(frozen=True, slots=True)
class PlantSideSettings(Settings):
    """The plant side of the loop (PLANT_SIDE_TABLE): the plant, the CCD, the current
    sensor and the disturbance profile, each its part's own Settings."""

    TABLE: ClassVar[ParamTable] = PLANT_SIDE_TABLE
    plant: PlantSettings
    ccd: CcdSettings
    current_sensor: CurrentSensorSettings
    disturbance: DisturbanceSettings


@dataclass(frozen=True, slots=True)
class LoopSettings(Settings):
    """The whole loop (LOOP_TABLE): the plant side's parts, the estimator and the
    controller, each its part's own Settings (the estimator and the controller carry
    their own model of the plant, from the same specs as the plant's)."""

    TABLE: ClassVar[ParamTable] = LOOP_TABLE
    plant: PlantSettings
    ccd: CcdSettings
    current_sensor: CurrentSensorSettings
    disturbance: DisturbanceSettings
    estimator: EstimatorSettings
    controller: ControllerSettings

    @property
    def plant_side(self) -> PlantSideSettings:
        """The plant side's parts of this loop, as one object."""
        return PlantSideSettings(self.plant, self.ccd, self.current_sensor, self.disturbance)

    @property
    def control_period(self) -> float:
        """The loop's sampling period T_s [s] (one spec, shared by every part)."""
        return self.controller.control_period
