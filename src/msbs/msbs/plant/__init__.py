"""The plant of the axial axis, pure: the rod and its coil (`Plant` from `PlantSettings`,
Eqs. 10-14), the coil force law g(x) (`ForceLaw`, `PlantModel`, Eqs. 1-9) and a measured one
(`Calibration`), the sensors (`CcdSensor`, `CurrentSensor`) and the disturbances
(`make_profile` from `DisturbanceSettings`). The nodes over them are in msbs_plant.
"""

from msbs.plant.calibration import Calibration, CalibrationError
from msbs.plant.disturbance import SCENARIOS, DisturbanceSettings, Profile, make_profile
from msbs.plant.force import ForceLaw, PlantModel
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings

__all__ = [
    "SCENARIOS",
    "Calibration",
    "CalibrationError",
    "CcdSensor",
    "CcdSettings",
    "CurrentSensor",
    "CurrentSensorSettings",
    "DisturbanceSettings",
    "ForceLaw",
    "Plant",
    "PlantModel",
    "PlantSettings",
    "Profile",
    "make_profile",
]
