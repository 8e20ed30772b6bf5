"""The cores' typed settings (msbs.params.Settings): built from the ParamSpec tables
(defaults, kinds and ranges from the specs), refused with the reason when wrong; one
update order on every core; the linearised loop (ClosedLoop) as a public API."""

from __future__ import annotations

import dataclasses
import inspect
import math
from typing import ClassVar

import numpy as np
import pytest

from msbs.control.dfcf import ControllerSettings, DfcfController, ExcitationSettings
from msbs.control.double_loop import DoubleLoop, Gains
from msbs.control.oracle import ORACLE, OracleEstimator
from msbs.estimation.estimators import Estimator, EstimatorSettings
from msbs.loop.simulator import settings
from msbs.loop.stability import ClosedLoop, frequency_response, linearise, spectral_radius
from msbs.params import PRESETS, ParamError, ParamTable, Settings
from msbs.plant.disturbance import DisturbanceSettings
from msbs.plant.force import PlantModel
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSettings, CurrentSensorSettings

ALL = (
    PlantModel,
    PlantSettings,
    CcdSettings,
    CurrentSensorSettings,
    DisturbanceSettings,
    EstimatorSettings,
    Gains,
    ExcitationSettings,
    ControllerSettings,
)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.__name__)
@pytest.mark.parametrize("preset", PRESETS)
def test_defaults_come_from_the_table(cls: type[Settings], preset: str) -> None:
    s = cls.from_table(preset)
    values = s.values()
    assert values == {n: cls.TABLE.defaults(preset)[n] for n in values}
    assert all(type(v) is cls.TABLE[n].kind for n, v in values.items())
    assert cls.from_values(values) == s  # the round trip is exact
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(s, dataclasses.fields(s)[0].name, 0)


def test_a_run_holds_every_block() -> None:
    v = settings("rig", "square", "leso")
    ctl = ControllerSettings.from_values(v)
    assert ctl.gains.k_c == 6.0 and ctl.compensation == "current"  # the leso mode's
    assert ctl.model == PlantSettings.from_values(v).model == PlantModel.from_table("rig")
    assert EstimatorSettings.from_values(v).leso_filter_cutoff == 100.0


def test_bad_names_and_values_are_refused_with_the_reason() -> None:
    with pytest.raises(ParamError, match=r"Gains holds no parameter 'k_pp'.*did you mean k_p"):
        Gains.from_table("paper-sim", {"k_pp": 1.0})
    with pytest.raises(ParamError, match="Gains holds no parameter 'k_m'"):
        Gains.from_table("paper-sim", {"k_m": 1.0})  # the controller's, not the loop's
    with pytest.raises(ParamError, match=r"k_p=-1\.0 is out of range"):
        Gains.from_table("paper-sim", {"k_p": -1.0})
    with pytest.raises(ParamError, match="k_p='fast' is not a number"):
        Gains.from_values({**Gains.from_table().values(), "k_p": "fast"})
    with pytest.raises(ParamError, match="Gains needs 'k_d': missing"):
        Gains.from_values({n: v for n, v in Gains.from_table().values().items() if n != "k_d"})
    with pytest.raises(ParamError, match="turns=250.5 is not a whole number"):
        PlantModel.from_values({**PlantModel.from_table().values(), "turns": 250.5})
    with pytest.raises(ParamError, match="coil_mode='both' is out of range"):
        PlantModel.from_values({**PlantModel.from_table().values(), "coil_mode": "both"})
    with pytest.raises(ParamError, match=r"u_max=1000.0 is out of range"):
        Gains.from_table().with_values(u_max=1000.0)
    # A what-if past a range stays possible, on purpose: from_values converts, the table
    # checked the ranges where the values came in.
    assert Gains.from_values({**Gains.from_table().values(), "u_max": 1000.0}).u_max == 1000.0
    assert Gains.from_table().with_values(k_p=600).k_p == 600.0


def test_a_settings_class_that_disagrees_with_its_table_is_refused() -> None:
    @dataclasses.dataclass(frozen=True, slots=True)
    class Typo(Settings):
        TABLE: ClassVar[ParamTable] = Gains.TABLE
        k_pp: float

    @dataclasses.dataclass(frozen=True, slots=True)
    class WrongKind(Settings):
        TABLE: ClassVar[ParamTable] = PlantModel.TABLE
        turns: float

    with pytest.raises(TypeError, match="Typo.k_pp is no parameter of its TABLE"):
        Typo.from_table()
    with pytest.raises(TypeError, match="WrongKind.turns is typed .*float.* its spec holds int"):
        WrongKind.from_table()


def test_one_update_order_on_every_core() -> None:
    """Signals first in the loop's order, validity flags last (msbs.control.dfcf)."""

    def names(f: object) -> list[str]:
        return [p for p in inspect.signature(f).parameters if p != "self"]  # type: ignore[arg-type]

    assert names(DfcfController.update) == ["y", "current", "f_hat", "y_valid", "i_valid"]
    assert names(Estimator.update) == ["y", "current", "y_valid", "i_valid"]
    assert names(OracleEstimator.update) == ["y", "current", "y_valid", "i_valid"]
    assert names(DoubleLoop.update)[:2] == ["y", "current"]
    assert names(Plant.step) == ["u", "f_d"]


@pytest.mark.parametrize("controller", ["pid", "dfcf", "leso", "oracle"])
def test_the_closed_loop_api_is_the_stability_check(controller: str) -> None:
    v = settings("paper-sim", "square", controller)
    loop = ClosedLoop(
        PlantSettings.from_values(v),
        ORACLE if controller == "oracle" else EstimatorSettings.from_values(v),
        ControllerSettings.from_values(v),
    )
    a, b, c = loop.state_space()
    a2, b2, c2 = linearise(v)
    assert np.array_equal(a, a2) and np.array_equal(b, b2) and np.array_equal(c, c2)
    assert loop.jacobian() is a  # computed once
    assert loop.spectral_radius() == spectral_radius(v) < 1.0
    assert max(abs(loop.eigenvalues())) == loop.spectral_radius()
    freqs = [0.5, 5.0, 50.0]
    assert np.array_equal(loop.frequency_response(freqs), frequency_response(v, freqs))
    # The static gain x/f_d at 0.5 Hz: below 1/(k_p |g|) = 44 mm/N, the PID's spring.
    assert abs(loop.frequency_response([0.5])[0]) < 0.045
    assert loop.check() is None
    lo, hi = loop.target_margin()
    assert lo == pytest.approx(0.048) and hi == pytest.approx(0.24 - 0.048)


def test_the_closed_loop_names_an_unstable_loop() -> None:
    p, e = PlantSettings.from_table(), EstimatorSettings.from_table()
    ctl = ControllerSettings.from_table("paper-sim", {"k_m": 105.0})
    loop = ClosedLoop(p, e, ctl)
    assert loop.spectral_radius() > 1.0  # the paper's Fig. 8 divergence
    reason = loop.check()
    assert reason is not None and "unstable" in reason
    far = ControllerSettings.from_table("paper-sim", {"target": 0.2399})
    reason = ClosedLoop(p, e, far).check()
    assert reason is not None and "no margin" in reason
    assert math.isfinite(ClosedLoop(p, e, far).spectral_radius())
