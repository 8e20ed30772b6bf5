"""The 6-DOF loop's period: the loop's one definition (msbs.loop.step) with the pose, ten
coils and five estimates where the one axis has floats (issue 24; docs/model-6dof.md,
Section 13).

One period k, in msbs.loop.step's order:

1. C1 samples the pose (x, y, z, pitch, yaw) and the ten current sensors the coils'
   currents at the period's start (`SixDofPlantSide.sample`; msbs.sixdof.sensor);
2. the controller answers pose(k), I(k) with the five estimates of sample k-1 (five zeros
   before the first: msbs.sixdof.controller);
3. the estimator takes sample k (msbs.sixdof.estimation), for period k+1;
4. the plant holds the ten voltages over the period (`SixDofPlantSide.hold`;
   msbs.sixdof.loop_plant) under the five loads of t = k T_s (msbs.sixdof.loads), the
   moments about the rod's own axes at its attitude of the period's start.

The halves are msbs.loop.step's: `SixDofPlantSide` is a `PlantHalf` (what the stage-3
plant node will do), `SixDofControls` a `PeriodControls` (what the estimator and
controller nodes will do), so the graph's timing (msbs.loop.step.LAGS: the pose and the
currents at lag 0, the estimate at lag 1) is this loop's, and a lockstep run can match it
sample for sample. `SixDofLoop.step(loads)` runs the four steps; `advance()` takes the
loads of its own `Loads` at the plant's time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from msbs.estimation.estimators import EstimatorSettings
from msbs.loop.step import PeriodControls
from msbs.sixdof.coils import COILS
from msbs.sixdof.control_params import SIXDOF_ESTIMATE_AXES
from msbs.sixdof.controller import SixDofCommand, SixDofController, SixDofControllerSettings
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.loads import Loads, LoadSettings, StartSettings, world_loads
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import quat_from_angles
from msbs.sixdof.sensor import (
    CoilCurrentSensor,
    CoilCurrentSettings,
    PoseSensor,
    PoseSensorSettings,
)
from msbs.sixdof.support import LiftReference, LiftSettings, Support, SupportSettings
from msbs.sixdof.table import WrenchTableSettings, hover_pose

__all__ = [
    "SixDofControls",
    "SixDofLoop",
    "SixDofPeriod",
    "SixDofPlantSide",
    "lift_reference_of",
    "support_of",
]

_ALL_VALID = (True,) * 5


class SixDofPlantSide:
    """The plant half of the 6-DOF period (steps 1 and 4; msbs.loop.step.PlantHalf): C1 and
    the current sensors sample the plant at the period's start, the plant holds the
    voltages over the period under the five loads.

    `c1` and `amps` None are ideal sensors (the true pose and currents, always valid)."""

    __slots__ = ("_axis", "amps", "c1", "plant")

    def __init__(
        self,
        plant: LoopPlant,
        c1: PoseSensor | None = None,
        amps: CoilCurrentSensor | None = None,
    ) -> None:
        self.plant = plant
        self.c1 = c1
        self.amps = amps
        # The rod's axis at the period's start, asked only when a moment needs it.
        self._axis = lambda: plant.axis

    def sample(self) -> tuple[list[float], list[bool], list[float], bool]:
        """Step 1: (pose, per-axis validity, coil currents [A], valid) of the plant now,
        C1 first (each sensor has its own generator: the order is a convention)."""
        p = self.plant
        if self.c1 is None:
            y, y_ok = list(p.pose), list(_ALL_VALID)
        else:
            y, y_ok = self.c1.sample(p.pose)
        if self.amps is None:
            return y, y_ok, list(p.currents), True
        i, i_ok = self.amps.sample(p.currents)
        return y, y_ok, i, i_ok

    def hold(self, u: Sequence[float], load: Sequence[float]) -> None:
        """Step 4: the plant over one period with the coil voltages `u` [V] (10) held
        (each clamped at its chopper's u_max by the plant) and the five loads `load` as
        named (f_d along -x, F_y, F_z [N], M_pitch, M_yaw [N m]: msbs.sixdof.loads)."""
        force, torque = world_loads(load, self._axis)
        self.plant.step(u, force, torque)


class SixDofControls(
    PeriodControls[Sequence[float], Sequence[float], Sequence[bool], list[float], SixDofCommand]
):
    """The digital half of the 6-DOF period (steps 2 and 3; msbs.loop.step.PeriodControls):
    the controller answers sample k with the five estimates of sample k-1, then the
    estimator takes sample k. `f_hat` is five zeros before the first sample."""

    __slots__ = ()
    estimator: SixDofEstimator
    controller: SixDofController

    def __init__(self, estimator: SixDofEstimator, controller: SixDofController) -> None:
        super().__init__(estimator, controller, [0.0] * 5)


class SixDofPeriod(NamedTuple):
    """What one period of `SixDofLoop.step` saw and did: its start time `t` = k T_s [s];
    the true `pose` (5) and the plant's attitude `q` (4) and world angular momentum `L`
    (3) [N m s] at its start, the true `currents` [A] (10); the measured pose `y` with
    its flags `y_valid`, the measured currents `currents_measured` with `i_valid`; the
    controller's `command` (reused by the controller: copy what you keep), the five
    `loads` held over the period, and the five estimates `f_hat` the estimator made of
    this sample (used in the next period; the estimator's own list: copy to keep)."""

    t: float
    pose: tuple[float, float, float, float, float]
    q: list[float]
    L: list[float]
    currents: list[float]
    y: list[float]
    y_valid: list[bool]
    currents_measured: list[float]
    i_valid: bool
    command: SixDofCommand
    loads: Sequence[float]
    f_hat: list[float]


def support_of(values: Mapping[str, object], plant: LoopPlant) -> Support | None:
    """The support under `plant` when the run's values ask for one, else None
    (msbs.sixdof.support; absent in every scenario but the lift-off). The offline loop
    and the graph's plant node both build it here."""
    sup = SupportSettings.from_values(values) if "support" in values else None
    if sup is None or sup.support == "none":
        return None
    m = plant.settings.model
    return Support(
        sup,
        m.rod_radius,
        m.rod_length,
        m.mass,
        float(plant.J[1]),
        float(hover_pose(plant.settings)[0]),
        plant.dt,
    )


def lift_reference_of(values: Mapping[str, object], ctl: SixDofController) -> LiftReference | None:
    """`ctl`'s lift-off reference when the run's values ask for one (lift_time > 0),
    else None (the offline loop and the graph's controller node both build it here)."""
    lift = LiftSettings.from_values(values) if "lift_time" in values else None
    if lift is None or lift.lift_time <= 0.0:
        return None
    return LiftReference(lift, ctl)


def _lift_off(values: Mapping[str, object], plant: LoopPlant, ctl: SixDofController) -> None:
    """The support under `plant` and the lift-off reference of `ctl` when the run's values
    ask for them (msbs.sixdof.support; both absent in every scenario but the lift-off)."""
    plant.support = support_of(values, plant)
    ctl.reference = lift_reference_of(values, ctl)


class SixDofLoop:
    """The whole 6-DOF loop, stepped one period at a time: `step(loads)` runs steps 1-4
    of the module docstring and returns the `SixDofPeriod`; `advance()` steps with the
    loads of `loads` at the plant's time k T_s.

    Built from its halves, or from a run's flat values with `from_values`
    (msbs.sixdof.simulator.settings_6dof: what `simulate_6dof` and `msbs sim --dof 6`
    run)."""

    __slots__ = ("controls", "loads", "plant_side", "values")

    def __init__(
        self,
        plant_side: SixDofPlantSide,
        controls: SixDofControls,
        loads: Loads | None = None,
        values: Mapping[str, object] | None = None,
    ) -> None:
        self.plant_side = plant_side
        self.controls = controls
        self.loads = loads
        self.values = values

    @classmethod
    def from_values(cls, values: Mapping[str, object]) -> SixDofLoop:
        """The loop of a run's values: the plant at its start pose with C1 and the current
        sensors, the estimator and the controller (one K table for the plant and the
        controller when their models are the same: the same nodes either way), the loads."""
        plant_s = SixDofSettings.from_values(values)
        ctl_s = SixDofControllerSettings.from_values(values)
        table_s = WrenchTableSettings.from_values(values)
        plant = LoopPlant(plant_s, table_settings=table_s)
        same = ctl_s.model == plant_s and ctl_s.table == table_s
        ctl = SixDofController(ctl_s, plant.table if same else None)
        est = SixDofEstimator(
            EstimatorSettings.from_values(values),
            ctl_s.model,
            ctl.table,
            SIXDOF_ESTIMATE_AXES[ctl_s.estimate_axes],
        )
        start = StartSettings.from_values(values)
        plant.reset(
            np.array([plant_s.x0, start.y0, start.z0]), quat_from_angles(start.pitch0, start.yaw0)
        )
        _lift_off(values, plant, ctl)
        side = SixDofPlantSide(
            plant,
            PoseSensor(PoseSensorSettings.from_values(values)),
            CoilCurrentSensor(CoilCurrentSettings.from_values(values), COILS),
        )
        loads = Loads(LoadSettings.from_values(values))
        return cls(side, SixDofControls(est, ctl), loads, dict(values))

    @property
    def plant(self) -> LoopPlant:
        """The plant the loop steps (its state and step count k)."""
        return self.plant_side.plant

    def step(self, load: Sequence[float]) -> SixDofPeriod:
        """One control period with the five loads `load` held over it: sample, command
        (with the estimates of the period before), estimate, hold (module docstring)."""
        side = self.plant_side
        p = side.plant
        t, pose, currents = p.t, p.pose, p.currents
        q, ang = p.attitude
        y, y_ok, i_m, i_ok = side.sample()
        c = self.controls.update(y, i_m, y_ok, i_ok)
        f_hat = self.controls.f_hat
        side.hold(c.voltages, load)
        # tuple.__new__ builds the named tuple without its Python-level __new__ (0.5 us).
        return tuple.__new__(
            SixDofPeriod, (t, pose, q, ang, currents, y, y_ok, i_m, i_ok, c, load, f_hat)
        )

    def advance(self) -> SixDofPeriod:
        """One period with the loop's own loads at t = k T_s."""
        if self.loads is None:
            raise ValueError("this SixDofLoop has no loads: call step(load)")
        return self.step(self.loads.axes(self.plant_side.plant.t))
