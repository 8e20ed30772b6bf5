"""The loop's one definition: what happens in one control period T_s (2 kHz), in which
order, and which sample each part sees.

One period k, as the ROS graph runs it and as every offline tool reproduces it:

1. the sensors sample the plant at the period's start: the CCD turns the rod position
   x(k) into y(k), the current sensor the coil current I(k) into I_m(k)
   (msbs.plant.sensors; ideal sensors pass the truth through);
2. the controller computes u(k) from y(k), I_m(k) and the estimate f_hat(k-1) of the
   period before (the double loop of Eq. 16 with the DFCF of Eq. 25): it never waits
   for the estimator, so the estimate reaches it one period late (f_hat(-1) = 0);
3. the estimator takes sample k (the TD chain of Eqs. 19-24, the LESO or the oracle)
   and gives f_hat(k), which the controller uses in period k+1;
4. the plant holds u(k) over the period (zero-order hold) with the disturbance f_d(k)
   applied over it (Eqs. 10-14, `Plant.step(u, f_d)`).

The parts: `PlantSide` (steps 1 and 4: what a rig or its emulator does), `Controls`
(steps 2 and 3: what the estimator and controller nodes do, and what a replay of a bag
re-runs) and `Loop` (the four in order: `Loop.step(f_d)`). The same period holds for the
6-DOF loop, with vectors where the one axis has floats (the pose, ten currents, five
estimates; msbs.sixdof.step): the digital half is generic over what its sample and its
estimate are (`PeriodControls`; `Controls` is the one axis's), and `PlantHalf`,
`ControllerHalf` and `EstimatorHalf` say what either half must offer, whatever the number
of axes. `LAGS` says the same timing as data, channel by channel, for the lockstep
sequencing (msbs.loop.lockstep): a ROS run in lockstep therefore reproduces `Loop.step`
exactly.

Who runs this step: `msbs.loop.simulator.simulate` (`msbs sim`), the linearised loop
(msbs.loop.stability.ClosedLoop: the Jacobian of `Loop.step` with ideal sensors at the
target), `msbs_report.replay` (the `Controls` half over a bag's samples), the rig
emulator (the `PlantSide` half) and the lockstep tests.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final, Generic, Protocol, TypeVar

from msbs.control.dfcf import Command, ControllerSettings, DfcfController
from msbs.control.oracle import OracleEstimator, is_oracle
from msbs.estimation.estimators import Estimator, EstimatorSettings, make_estimator
from msbs.plant.disturbance import DisturbanceSettings, Profile, make_profile
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings

__all__ = [
    "LAGS",
    "LEADS",
    "ControllerHalf",
    "Controls",
    "EstimatorHalf",
    "Loop",
    "Period",
    "PeriodControls",
    "PlantHalf",
    "PlantSide",
]

# Which sample each part of the loop uses in period k, per input channel: lag 0 is
# sample k itself, lag 1 the output of period k-1 (command k uses f_hat(k-1)). These
# are the lags of each node's lockstep Sequencer (msbs.loop.lockstep; the ROS nodes
# declare the same per input, tests/msbs/test_lockstep.py runs the graph with these).
LAGS: Final[Mapping[str, Mapping[str, int]]] = {
    "ccd": {"state": 0},
    "estimator": {"position": 0, "current": 0},
    "controller": {"position": 0, "current": 0, "estimate": 1},
}
# How far past its next step a lockstep source may run while it waits for a part
# (Sequencer's `lead`): the estimator 2, since its output is needed only one period
# later; every other part 1.
LEADS: Final[Mapping[str, int]] = {"ccd": 1, "estimator": 2, "controller": 1}

# What a period's sample and estimate are: floats on the one axis, vectors in 6 DOF.
_Y = TypeVar("_Y")  # the position sample: y [m], or the pose (x, y, z, pitch, yaw)
_I = TypeVar("_I")  # the coil current sample: I [A], or the ten currents
_V = TypeVar("_V")  # the position's validity: one flag, or one per axis
_E = TypeVar("_E")  # the estimate: f_hat [N], or one per axis
_C = TypeVar("_C")  # the controller's command
# The same, with the variance a protocol needs (arguments in, results out).
_Yi = TypeVar("_Yi", contravariant=True)
_Ii = TypeVar("_Ii", contravariant=True)
_Vi = TypeVar("_Vi", contravariant=True)
_Ei = TypeVar("_Ei", contravariant=True)
_Ui = TypeVar("_Ui", contravariant=True)
_Li = TypeVar("_Li", contravariant=True)
_Yo = TypeVar("_Yo", covariant=True)
_Io = TypeVar("_Io", covariant=True)
_Vo = TypeVar("_Vo", covariant=True)
_Eo = TypeVar("_Eo", covariant=True)
_Co = TypeVar("_Co", covariant=True)
# A sample is valid unless said otherwise, whatever its flags' type (one, or per axis: a
# controller and an estimator read True as every axis valid only on the one axis, so the
# 6-DOF loop always passes its flags).
_VALID: Any = True


class PlantHalf(Protocol[_Yo, _Vo, _Io, _Ui, _Li]):
    """What the plant half of a period offers (steps 1 and 4): `PlantSide` for the one
    axis, msbs.sixdof.step.SixDofPlantSide for six."""

    def sample(self) -> tuple[_Yo, _Vo, _Io, bool]:
        """Step 1: (position, its validity, coil current(s), their validity) now."""
        ...

    def hold(self, u: _Ui, load: _Li, /) -> None:
        """Step 4: the plant over one period with the voltage(s) `u` held under `load`."""
        ...


class ControllerHalf(Protocol[_Yi, _Ii, _Ei, _Vi, _Co]):
    """A controller in the loop's argument order (docs/architecture.md): the sample's
    values, the estimate of the period before, the validity flags last."""

    def update(self, y: _Yi, current: _Ii, f_hat: _Ei, y_valid: _Vi, i_valid: bool, /) -> _Co:
        """Answer sample k with the estimate of sample k-1: the command."""
        ...


class EstimatorHalf(Protocol[_Yi, _Ii, _Vi, _Eo]):
    """An estimator in the loop's argument order: the sample's values, then its flags."""

    def update(self, y: _Yi, current: _Ii, y_valid: _Vi, i_valid: bool, /) -> _Eo:
        """Take sample k: the estimate the controller uses in period k+1."""
        ...


class PlantSide:
    """The plant half of the loop (steps 1 and 4): the sensors sample the plant at the
    period's start, the plant holds the voltage over the period.

    `ccd` and `current_sensor` None are ideal sensors (the true x [m] and I [A], always
    valid), as the linearised loop uses them."""

    __slots__ = ("ccd", "current_sensor", "plant")

    def __init__(
        self,
        plant: Plant,
        ccd: CcdSensor | None = None,
        current_sensor: CurrentSensor | None = None,
    ) -> None:
        self.plant = plant
        self.ccd = ccd
        self.current_sensor = current_sensor

    def sample(self) -> tuple[float, bool, float, bool]:
        """Step 1: (y [m], y valid, I_m [A], I valid) of the plant as it is now, the CCD
        first (each sensor has its own noise generator, so the order is a convention)."""
        p = self.plant
        y, y_ok = (p.x, True) if self.ccd is None else self.ccd.sample(p.x)
        i, i_ok = (p.i, True) if self.current_sensor is None else self.current_sensor.sample(p.i)
        return y, y_ok, i, i_ok

    def hold(self, u: float, f_d: float) -> None:
        """Step 4: the plant over one period with voltage `u` [V] held (zero-order hold,
        clamped at the chopper's u_max by the plant) and disturbance `f_d` [N]."""
        self.plant.step(u, f_d)


class PeriodControls(Generic[_Y, _I, _V, _E, _C]):
    """The digital half of a period (steps 2 and 3), for any sample type: the controller
    answers sample k with the estimate of sample k-1, then the estimator takes sample k.

    `f_hat` is the estimate the controller uses next, `f_hat0` before the first sample
    (as at sample 0 of the graph). `Controls` is the one-axis loop's; the 6-DOF loop's
    (msbs.sixdof.step.SixDofControls) takes the pose, ten currents and five estimates."""

    __slots__ = ("controller", "estimator", "f_hat")

    def __init__(
        self,
        estimator: EstimatorHalf[_Y, _I, _V, _E],
        controller: ControllerHalf[_Y, _I, _E, _V, _C],
        f_hat0: _E,
    ) -> None:
        self.estimator = estimator
        self.controller = controller
        self.f_hat = f_hat0

    def update(
        self,
        y: _Y,
        current: _I,
        y_valid: _V = _VALID,
        i_valid: bool = True,
    ) -> _C:
        """Answer sample k (position `y` [m], coil current `current` [A], their validity;
        in 6 DOF the pose, the ten currents and the per-axis flags): the controller's
        command for period k (reused by the controller: copy what you keep), computed
        before the estimator takes the sample; `f_hat` is then f_hat(k)."""
        c = self.controller.update(y, current, self.f_hat, y_valid, i_valid)
        self.f_hat = self.estimator.update(y, current, y_valid, i_valid)
        return c


class Controls(PeriodControls[float, float, bool, float, Command]):
    """The one-axis loop's digital half (PeriodControls): the controller answers sample k
    with the estimate of sample k-1, then the estimator takes sample k.

    `f_hat` [N] is the estimate the controller uses next (0 before the first sample,
    as at sample 0 of the graph). `estimator` is a disturbance estimator
    (msbs.estimation.estimators) or the oracle (msbs.control.oracle)."""

    __slots__ = ()
    estimator: Estimator | OracleEstimator
    controller: DfcfController

    def __init__(self, estimator: Estimator | OracleEstimator, controller: DfcfController) -> None:
        super().__init__(estimator, controller, 0.0)


@dataclass(slots=True)
class Period:
    """What one period of `Loop.step` saw and did: its start time `t` = k T_s [s], the
    true position `x` [m] and coil current `current` [A] sampled, the measurements `y`
    [m] and `current_measured` [A] with their validity, the command `voltage` [V] (as
    the controller gave it, before the plant's clamp) and `current_reference` [A], the
    disturbance `f_d` [N] held over the period, and the estimate `f_hat` [N] the
    estimator made of this sample (used in the next period)."""

    t: float
    x: float
    current: float
    y: float
    y_valid: bool
    current_measured: float
    i_valid: bool
    voltage: float
    current_reference: float
    f_d: float
    f_hat: float


class Loop:
    """The whole loop, stepped one period at a time: `step(f_d)` runs steps 1-4 of the
    module docstring and returns the `Period`.

    Built from its parts (`PlantSide`, `Controls`), or from a run's flat values with
    `from_values` (what `simulate` and `msbs sim` run). `values` and `profile` (the
    disturbance f_d(t) [N]) are the run's, when it has them: `advance()` steps with
    f_d = profile(k T_s), and `simulate(loop, duration)` needs both."""

    __slots__ = ("controls", "plant_side", "profile", "values")

    def __init__(
        self,
        plant_side: PlantSide,
        controls: Controls,
        profile: Profile | None = None,
        values: Mapping[str, object] | None = None,
    ) -> None:
        self.plant_side = plant_side
        self.controls = controls
        self.profile = profile
        self.values = values

    @classmethod
    def from_values(
        cls,
        values: Mapping[str, object],
        *,
        plant_values: Mapping[str, object] | None = None,
        profile: Profile | None = None,
    ) -> Loop:
        """The loop of a run's values (msbs.loop.simulator.settings): the plant with its
        CCD and current sensor, the estimator (or the oracle, which sees `profile`) and
        the controller. `plant_values` (default `values`) builds the true plant and its
        sensors, so the plant can differ from the model the estimator and controller
        carry; `profile` replaces the disturbance of `values`."""
        true = values if plant_values is None else plant_values
        control = ControllerSettings.from_values(values)
        side = PlantSide(
            Plant(PlantSettings.from_values(true)),
            CcdSensor(CcdSettings.from_values(true)),
            CurrentSensor(CurrentSensorSettings.from_values(true)),
        )
        if profile is None:
            profile = make_profile(DisturbanceSettings.from_values(values))
        est: Estimator | OracleEstimator = (
            OracleEstimator(profile, control.control_period)
            if is_oracle(values)
            else make_estimator(EstimatorSettings.from_values(values))
        )
        return cls(side, Controls(est, DfcfController(control)), profile, dict(values))

    @property
    def plant(self) -> Plant:
        """The plant the loop steps (its state x, v, I and step count k)."""
        return self.plant_side.plant

    def step(self, f_d: float) -> Period:
        """One control period with disturbance `f_d` [N] held over it: sample, command
        (with the estimate of the period before), estimate, hold (module docstring)."""
        side = self.plant_side
        p = side.plant
        t, x, i = p.t, p.x, p.i
        y, y_ok, i_m, i_ok = side.sample()
        c = self.controls.update(y, i_m, y_ok, i_ok)
        u, i_ref = c.voltage, c.current_reference
        f_hat = self.controls.f_hat
        side.hold(u, f_d)
        return Period(t, x, i, y, y_ok, i_m, i_ok, u, i_ref, f_d, f_hat)

    def advance(self) -> Period:
        """One period with the loop's own disturbance, f_d = profile(k T_s)."""
        if self.profile is None:
            raise ValueError("this Loop has no disturbance profile: call step(f_d)")
        return self.step(self.profile(self.plant_side.plant.t))
