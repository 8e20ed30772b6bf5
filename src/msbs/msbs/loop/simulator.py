"""Offline closed loop: plant, CCD, current sensor, estimator and controller at T_s.

The timing is the ROS graph's: at step k the sensors sample the plant, the controller
computes u(k) from y(k), I(k) and the freshest estimate it has (computed from sample
k-1: it never waits for the estimator), the estimator then takes sample k, and the plant
holds u(k) over the period. A lockstep ROS run therefore reproduces this loop exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from msbs.analysis import metrics
from msbs.control.dfcf import ControllerSettings, DfcfController
from msbs.control.oracle import ORACLE_MODES, OracleEstimator, is_oracle
from msbs.control.params import CONTROLLER_MODES, CONTROLLER_PARAMS
from msbs.estimation.estimators import EstimatorSettings, make_estimator
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.loop.stability import ClosedLoop
from msbs.params import (
    DISTURBANCE_PARAMS,
    PLANT_PARAMS,
    SENSOR_PARAMS,
    ParamError,
    ParamTable,
    check_preset,
)
from msbs.plant.disturbance import SCENARIOS, DisturbanceSettings, Profile, make_profile
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings

# The longest run `msbs sim` and `msbs run` take: every sample is kept for the metrics
# (the simulator holds about 260 B per step, measured: 600 s at 2 kHz is 1.2 M steps,
# ~320 MB and ~15 s of wall time), and a typo such as --duration 1e9 must be refused,
# not start a run that never ends.
MAX_DURATION_S = 600.0

ALL_PARAMS = ParamTable.union(
    PLANT_PARAMS, SENSOR_PARAMS, DISTURBANCE_PARAMS, ESTIMATOR_PARAMS, CONTROLLER_PARAMS
)
# Every `--controller NAME` of the offline loop: the graph's plus the oracle.
SIM_CONTROLLERS: dict[str, dict[str, object]] = {**CONTROLLER_MODES, **ORACLE_MODES}


def settings(
    preset: str = "paper-sim",
    scenario: str = "none",
    controller: str = "pid",
    overrides: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """Every parameter's value for one run: preset, then scenario and controller, then
    the user's overrides, each validated against its spec."""
    check_preset(preset)
    if scenario not in SCENARIOS:
        raise ParamError(f"scenario={scenario!r} is unknown: allowed {', '.join(SCENARIOS)}")
    if controller not in SIM_CONTROLLERS:
        raise ParamError(
            f"controller={controller!r} is unknown: allowed {', '.join(SIM_CONTROLLERS)}"
        )
    chosen: dict[str, object] = {**SCENARIOS[scenario], **SIM_CONTROLLERS[controller]}
    chosen = {k: v[preset] if isinstance(v, Mapping) else v for k, v in chosen.items()}
    chosen.update(overrides or {})
    values: dict[str, object] = {**ALL_PARAMS.resolve(preset, chosen)}
    values["preset"] = preset
    values["scenario"] = scenario
    values["controller"] = controller
    return values


@dataclass
class SimResult:
    """One run of `simulate`: its settings, every step's series and the two verdicts."""

    settings: dict[str, object]
    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    current: list[float] = field(default_factory=list)
    voltage: list[float] = field(default_factory=list)
    f_d: list[float] = field(default_factory=list)
    f_hat: list[float] = field(default_factory=list)
    current_measured: list[float] = field(default_factory=list)  # the current sensor's I(k)
    held_in_gap: bool = True  # in the gap, finite, not pinned at the chopper limit
    spectral_radius: float = 0.0
    wall_s: float = 0.0

    @property
    def stable(self) -> bool:
        """Both verdicts at once (held in the gap and small-signal stable), for callers
        that want a usable run; the metrics report each under its own name."""
        return self.held_in_gap and self.spectral_radius < 1.0

    def metrics(self) -> dict[str, object]:
        """The shared metrics (msbs.analysis.metrics) and this run's two verdicts."""
        c = ControllerSettings.from_values(self.settings)
        est = None if c.compensation == "none" else self.f_hat
        dt = c.control_period
        out = metrics.compute(
            self.t,
            self.x,
            c.gains.target,
            self.f_d,
            est,
            voltage=self.voltage,
            u_max=c.gains.u_max,
            dt=dt,
        )
        out["small_signal_stable"] = self.spectral_radius < 1.0
        out["held_in_gap"] = self.held_in_gap
        out["sim_s"] = len(self.t) * dt
        out["spectral_radius"] = self.spectral_radius
        out["wall_s"] = self.wall_s
        return out


def check_duration(duration: float, dt: float) -> int:
    """The number of steps of a run of `duration` simulated seconds at period `dt`, or
    ParamError naming what is wrong (not positive, not finite, under one period, over
    MAX_DURATION_S)."""
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ParamError(f"duration={duration!r} must be a positive number of seconds")
    if duration > MAX_DURATION_S:
        raise ParamError(
            f"duration={duration:g} s is too long: at most {MAX_DURATION_S:g} s "
            "(every sample is kept for the metrics)"
        )
    steps = round(duration / dt)
    if steps < 1:
        raise ParamError(f"duration={duration:g} s is shorter than one control period ({dt:g} s)")
    return steps


def simulate(
    values: Mapping[str, object],
    duration: float,
    *,
    plant_values: Mapping[str, object] | None = None,
    profile: Profile | None = None,
) -> SimResult:
    """Run the loop for `duration` s. `plant_values` (default `values`) builds the true
    plant and its sensors, so a plant can differ from the model the estimator and the
    controller carry (calibration, identification); `profile` replaces the disturbance
    profile of `values` (known static loads, sine loads)."""
    control = ControllerSettings.from_values(values)
    dt = control.control_period
    steps = check_duration(duration, dt)
    true = values if plant_values is None else plant_values
    plant = Plant(PlantSettings.from_values(true))
    ccd = CcdSensor(CcdSettings.from_values(true))
    amp = CurrentSensor(CurrentSensorSettings.from_values(true))
    if profile is None:
        profile = make_profile(DisturbanceSettings.from_values(values))
    est = (
        OracleEstimator(profile, dt)
        if is_oracle(values)
        else make_estimator(EstimatorSettings.from_values(values))
    )
    ctl = DfcfController(control)
    res = SimResult(dict(values))
    t_l, x_l, y_l, i_l, u_l, f_l, fh_l = (
        res.t,
        res.x,
        res.y,
        res.current,
        res.voltage,
        res.f_d,
        res.f_hat,
    )
    im_l = res.current_measured
    u_max = plant.u_max
    pinned = 0
    f_hat = 0.0
    start = time.perf_counter()
    for k in range(steps):
        t = k * dt
        f_d = profile(t)
        y, y_ok = ccd.sample(plant.x)
        i_m, i_ok = amp.sample(plant.i)
        u = ctl.update(y, i_m, f_hat, y_ok, i_ok).voltage
        f_hat = est.update(y, i_m, y_ok, i_ok)
        t_l.append(t)
        x_l.append(plant.x)
        y_l.append(y)
        i_l.append(plant.i)
        u_l.append(u)
        f_l.append(f_d)
        fh_l.append(f_hat)
        im_l.append(i_m)
        plant.step(u, f_d)
        if not plant.in_gap:
            break
        # Pinned at the chopper limit for 0.25 s: the loop has lost authority for good.
        pinned = pinned + 1 if abs(u) >= u_max else 0
        if pinned * dt >= 0.25:
            break
    # A linearly unstable loop may only limit-cycle on the chopper limit inside the gap
    # (the paper's Fig. 8 at k_m = 105): the core's small-signal check names it unstable,
    # a verdict of its own (SimResult.metrics: small_signal_stable).
    res.spectral_radius = ClosedLoop.from_values(values).spectral_radius()
    res.held_in_gap = plant.in_gap and pinned * dt < 0.25 and math.isfinite(plant.x)
    res.wall_s = time.perf_counter() - start
    return res
