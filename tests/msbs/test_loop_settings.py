"""The whole loop's settings (msbs.settings): one table of every loop parameter, made of
the parts' tables, and LoopSettings, one typed object made of the parts' Settings."""

from __future__ import annotations

import dataclasses

import pytest

from msbs.control.dfcf import ControllerSettings
from msbs.estimation.estimators import EstimatorSettings
from msbs.loop import check
from msbs.loop.simulator import ALL_PARAMS, settings
from msbs.params import PRESETS, ParamError, Settings
from msbs.plant.disturbance import DisturbanceSettings
from msbs.plant.model import PlantSettings
from msbs.plant.sensors import CcdSettings, CurrentSensorSettings
from msbs.settings import (
    LOOP_TABLE,
    NODE_TABLES,
    PLANT_SIDE_TABLE,
    LoopSettings,
    PlantSideSettings,
)

PARTS: dict[str, type[Settings]] = {
    "plant": PlantSettings,
    "ccd": CcdSettings,
    "current_sensor": CurrentSensorSettings,
    "disturbance": DisturbanceSettings,
    "estimator": EstimatorSettings,
    "controller": ControllerSettings,
}


def test_the_loop_table_is_its_parts_tables_and_defined_once() -> None:
    parts = {n for cls in PARTS.values() for n in cls.TABLE.names()}
    assert set(LOOP_TABLE.names()) == parts
    side = {n for f in dataclasses.fields(PlantSideSettings) for n in PARTS[f.name].TABLE.names()}
    assert set(PLANT_SIDE_TABLE.names()) == side
    # The simulator's and the whole-loop check's tables are this one definition.
    assert ALL_PARAMS is LOOP_TABLE
    assert check.TABLES is NODE_TABLES
    assert check.LOOP_NAMES <= set(LOOP_TABLE.names())
    # A spec two parts share is the same object in every part's table.
    for cls in PARTS.values():
        for s in cls.TABLE:
            assert LOOP_TABLE[s.name] is s, s.name


@pytest.mark.parametrize("preset", PRESETS)
def test_loop_settings_are_the_parts_settings(preset: str) -> None:
    loop = LoopSettings.from_table(preset)
    for name, cls in PARTS.items():
        assert getattr(loop, name) == cls.from_table(preset), name
    assert loop.values() == {n: v for n, v in LOOP_TABLE.defaults(preset).items()}
    assert loop.plant_side == PlantSideSettings.from_table(preset)
    assert loop.control_period == loop.plant.control_period == loop.estimator.control_period


def test_loop_settings_from_a_runs_values_and_shared_parameters_agree() -> None:
    values = settings("rig", "square", "dfcf", {"mass": 0.08, "u_max": 90, "k_p": 600})
    loop = LoopSettings.from_values(values)  # the run's extra keys (preset, ...) ignored
    assert loop.disturbance.disturbance == "square"
    assert loop.controller.gains.k_p == 600.0
    # One spec, one value: the plant's u_max is the controller's, the mass every model's.
    assert loop.plant.u_max == loop.controller.gains.u_max == 90.0
    assert isinstance(loop.plant.u_max, float)
    assert loop.plant.model.mass == loop.estimator.model.mass == loop.controller.model.mass
    assert loop.with_values(k_p=700.0).controller.gains.k_p == 700.0


def test_loop_settings_refuse_with_the_reason() -> None:
    with pytest.raises(ParamError, match=r"u_max=1000 is out of range: allowed \[1, 110\] V"):
        LoopSettings.from_table("paper-sim", {"u_max": 1000})
    with pytest.raises(ParamError, match=r"holds no parameter 'k_pp' \(did you mean k_p"):
        LoopSettings.from_table("paper-sim", {"k_pp": 1.0})
    with pytest.raises(ParamError, match="LoopSettings holds no parameter 'lockstep'"):
        LoopSettings.from_table("paper-sim", {"lockstep": True})  # a graph parameter
    values = settings()
    del values["k_c"]
    with pytest.raises(ParamError, match="needs 'k_c'"):
        LoopSettings.from_values(values)
