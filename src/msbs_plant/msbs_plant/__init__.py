"""Plant of the MSBS axial axis: the simulated plant, its sensors and disturbances, and
their two nodes (`plant_sim`, `ccd_sensor`).

The pure cores, usable without ROS (README, "Use the cores without ROS"): `Plant` built
from `PlantSettings` (Eqs. 10-14), `CcdSensor` / `CurrentSensor` from `CcdSettings` /
`CurrentSensorSettings`, `make_profile` from `DisturbanceSettings`.
"""

from msbs_plant.disturbance import SCENARIOS, DisturbanceSettings, Profile, make_profile
from msbs_plant.plant import Plant, PlantSettings
from msbs_plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings

__all__ = [
    "SCENARIOS",
    "CcdSensor",
    "CcdSettings",
    "CurrentSensor",
    "CurrentSensorSettings",
    "DisturbanceSettings",
    "Plant",
    "PlantSettings",
    "Profile",
    "make_profile",
]
