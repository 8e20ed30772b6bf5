"""Offline closed loop: plant, CCD, current sensor, estimator and controller at T_s.

`simulate` runs `msbs.loop.step.Loop.step`, the loop's one definition of a period (the
sensors sample the plant, the controller computes u(k) from y(k), I(k) and the estimate
of sample k-1, the estimator takes sample k, the plant holds u(k) over the period), and
keeps every period for the metrics. A lockstep ROS run has the same timing
(msbs.loop.step.LAGS), so it reproduces this loop exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from msbs.analysis import metrics
from msbs.control.dfcf import ControllerSettings
from msbs.control.params import CONTROLLERS
from msbs.loop.stability import ClosedLoop
from msbs.loop.step import Loop
from msbs.params import ParamError, check_preset
from msbs.plant.disturbance import SCENARIOS, Profile
from msbs.settings import LOOP_TABLE

# The longest run `msbs sim` and `msbs run` take: every sample is kept for the metrics
# (the simulator holds about 260 B per step, measured: 600 s at 2 kHz is 1.2 M steps,
# ~320 MB and ~15 s of wall time), and a typo such as --duration 1e9 must be refused,
# not start a run that never ends.
MAX_DURATION_S = 600.0

# Every loop parameter: the one table of msbs.settings (kept under this name for callers).
ALL_PARAMS = LOOP_TABLE
# Every `--controller NAME` of the offline loop: the one list's, the graph's and the
# offline ones (the oracle), in its order.
SIM_CONTROLLERS: dict[str, dict[str, object]] = {m.name: dict(m.values) for m in CONTROLLERS}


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
    names = {"preset": preset, "scenario": scenario, "controller": controller}
    return ALL_PARAMS.case(
        preset, names, {**SCENARIOS[scenario], **SIM_CONTROLLERS[controller]}, overrides
    )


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
    values: Loop | Mapping[str, object],
    duration: float,
    *,
    plant_values: Mapping[str, object] | None = None,
    profile: Profile | None = None,
) -> SimResult:
    """Run the loop for `duration` s: `Loop.step` (msbs.loop.step, the loop's one
    definition) once per control period, every period kept. `values` is a run's flat
    values (`settings`), or a `Loop` not yet stepped (`Loop.from_values`, which these
    build). `plant_values` (default `values`) builds the true plant and its sensors, so a
    plant can differ from the model the estimator and the controller carry (calibration,
    identification); `profile` replaces the disturbance profile of `values` (known static
    loads, sine loads)."""
    loop, run_values, profile = _loop(values, plant_values, profile)
    dt = ControllerSettings.from_values(run_values).control_period
    steps = check_duration(duration, dt)
    plant, step = loop.plant, loop.step
    res = SimResult(dict(run_values))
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
    start = time.perf_counter()
    for k in range(steps):
        t = k * dt
        s = step(profile(t))
        t_l.append(t)
        x_l.append(s.x)
        y_l.append(s.y)
        i_l.append(s.current)
        u_l.append(s.voltage)
        f_l.append(s.f_d)
        fh_l.append(s.f_hat)
        im_l.append(s.current_measured)
        if not plant.in_gap:
            break
        # Pinned at the chopper limit for 0.25 s: the loop has lost authority for good.
        pinned = pinned + 1 if abs(s.voltage) >= u_max else 0
        if pinned * dt >= 0.25:
            break
    # A linearly unstable loop may only limit-cycle on the chopper limit inside the gap
    # (the paper's Fig. 8 at k_m = 105): the core's small-signal check names it unstable,
    # a verdict of its own (SimResult.metrics: small_signal_stable).
    res.spectral_radius = ClosedLoop.from_values(run_values).spectral_radius()
    res.held_in_gap = plant.in_gap and pinned * dt < 0.25 and math.isfinite(plant.x)
    res.wall_s = time.perf_counter() - start
    return res


def _loop(
    values: Loop | Mapping[str, object],
    plant_values: Mapping[str, object] | None,
    profile: Profile | None,
) -> tuple[Loop, Mapping[str, object], Profile]:
    """The Loop `simulate` runs, its run's values and disturbance profile: built from flat
    values, or the caller's own (fresh, with its values and profile: the metrics and the
    verdicts need them)."""
    if not isinstance(values, Loop):
        values = Loop.from_values(values, plant_values=plant_values, profile=profile)
    elif plant_values is not None or profile is not None:
        raise ValueError("simulate(loop): plant_values and profile belong in Loop.from_values")
    if values.values is None or values.profile is None:
        raise ValueError("simulate(loop): the Loop needs its run's values and profile")
    if values.plant.k != 0:
        raise ValueError(
            f"simulate(loop): the Loop has already run {values.plant.k} periods: build a new one"
        )
    return values, values.values, values.profile
