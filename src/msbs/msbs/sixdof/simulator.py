"""The offline 6-DOF closed loop: plant, C1, coil current sensors, estimator and controller
at T_s, without ROS (issue 24 stage 2; docs/model-6dof.md, Section 13).

``settings_6dof(preset, scenario, controller, overrides)`` resolves every parameter of a
run, ``simulate_6dof(values, duration)`` runs it and returns a SixDofResult (every step's
series, and ``metrics()``: today's top-level x keys plus ``axes``, one entry per axis x,
y, z, pitch and yaw, ``condition_number_max`` and the loop's verdicts). ``msbs sim --dof 6``
is meant to be these two calls, as ``msbs sim`` is simulator.settings and simulate.

The loop is the loop's one definition of a period (msbs.loop.step), with vectors
(msbs.sixdof.step.SixDofLoop: a SixDofPlantSide and SixDofControls, as the one-axis
simulator runs Loop.step): at step k C1 and the current sensors sample the plant, the
controller computes the voltages from pose(k), I(k) and the estimates of sample k-1, the
estimator then takes sample k, and the plant holds the voltages over the period
(msbs.sixdof.loop_plant) under the loads of t = k T_s. So a lockstep ROS run (stage 3)
can reproduce it sample for sample.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from msbs.analysis import metrics
from msbs.control.params import CONTROLLER_MODES, CONTROLLER_PARAMS
from msbs.estimation.estimators import EstimatorSettings
from msbs.loop.simulator import check_duration
from msbs.params import DISTURBANCE_PARAMS, ParamError, ParamTable, check_preset
from msbs.plant.disturbance import SCENARIOS
from msbs.sixdof.coils import COILS
from msbs.sixdof.controller import AXES, SIXDOF_LOOP_CONTROL_TABLE
from msbs.sixdof.loads import LOAD_PARAMS, START_PARAMS
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SIXDOF_TABLE, SixDofSettings
from msbs.sixdof.rigid_body import inertia
from msbs.sixdof.sensor import POSE_SENSOR_PARAMS, CoilCurrentSettings
from msbs.sixdof.stability import SixDofClosedLoop
from msbs.sixdof.step import SixDofLoop
from msbs.sixdof.support import (
    LIFT_PARAMS,
    SUPPORT_PARAMS,
    Support,
    SupportSettings,
    liftoff_metrics,
)
from msbs.sixdof.table import hover_pose

__all__ = [
    "SIXDOF_CONTROLLERS",
    "SIXDOF_OFFLINE_SCENARIOS",
    "SIXDOF_PARAMS_ALL",
    "SIXDOF_SCENARIOS",
    "SixDofResult",
    "settings_6dof",
    "simulate_6dof",
]

# Every parameter of a 6-DOF run, each defined once in its block's table.
SIXDOF_PARAMS_ALL = ParamTable.union(
    SIXDOF_TABLE,
    POSE_SENSOR_PARAMS,
    CoilCurrentSettings.TABLE,
    DISTURBANCE_PARAMS,
    LOAD_PARAMS,
    START_PARAMS,
    SIXDOF_LOOP_CONTROL_TABLE,
    SUPPORT_PARAMS,
    LIFT_PARAMS,
)

# What `--scenario NAME` means in 6 DOF (docs Section 13). The x loads are the one-axis
# scenarios' (msbs.plant.disturbance.SCENARIOS), so the x swing compares with `msbs sim`.
SIXDOF_SCENARIOS: dict[str, dict[str, object]] = {
    # From 5 mm off in x (the one-axis x0), 1 mm in y and z, 10 mrad in pitch and yaw.
    "hover": {"y0": 0.001, "z0": -0.001, "pitch0": 0.01, "yaw0": -0.01},
    "square": {"disturbance": "square", "disturbance_amplitude": 0.3},
    "y-step": {"load_y": "step", "load_y_amplitude": 0.05},
    # 1 mN m: the 0.098 N of the paper's x step at a 10 mm arm.
    "pitch-step": {"load_pitch": "step", "load_pitch_amplitude": 0.001},
}
# The scenarios with the support and the lift reference (the 6-DOF graph's nodes model
# them too: `msbs run --dof 6` takes them, msbs_bringup.run_dof6).
SIXDOF_OFFLINE_SCENARIOS: dict[str, dict[str, object]] = {
    # The seed's Figure 10 (docs Section 18): the rod rests on its support under the x
    # target, is lifted to hover along a 1 s minimum-jerk ramp from 0.5 s, and the paper's
    # 0.098 N x step (a 10 g weight on a rope) comes on at 3 s.
    "liftoff": {
        "support": "edges",
        "x0": CONTROLLER_PARAMS["target"].default,
        "z0": SUPPORT_PARAMS["support_z"].default,
        "lift_time": 1.0,
        **SCENARIOS["step"],
        "disturbance_start": 3.0,
    },
}
# The controllers of the 6-DOF loop: the x axis's one-axis modes with the TD estimator.
SIXDOF_CONTROLLERS: dict[str, dict[str, object]] = {
    name: mode for name, mode in CONTROLLER_MODES.items() if mode.get("estimator", "td") == "td"
}
# The coils acting on each axis (docs Section 2), for each axis's largest coil effort.
AXIS_COILS: dict[str, tuple[int, ...]] = {
    "x": (0, 9),
    "y": (2, 4, 6, 8),
    "z": (1, 3, 5, 7),
    "pitch": (1, 3, 5, 7),
    "yaw": (2, 4, 6, 8),
}
PINNED_S = 0.25  # a coil at its chopper limit this long: the loop has lost authority
# The columns of a run's flat record (name, width), in the order the loop writes them.
_COLUMNS: tuple[tuple[str, int], ...] = (
    ("t", 1),
    ("pose", 5),
    ("measured", 5),
    ("q", 4),
    ("L", 3),
    ("currents", COILS),
    ("voltages", COILS),
    ("loads", 5),
    ("estimates", 5),
    ("demand", 5),
    ("achieved", 5),
    ("unmet", 1),
)
_WIDTH = sum(w for _, w in _COLUMNS)


def _number(value: object) -> float:
    """A resolved numeric parameter as a float (the values are checked floats already)."""
    if not isinstance(value, int | float):
        raise ParamError(f"expected a number, got {value!r}")
    return float(value)


def settings_6dof(
    preset: str = "paper-sim",
    scenario: str = "hover",
    controller: str = "dfcf",
    overrides: Mapping[str, object] | None = None,
) -> dict[str, object]:
    """Every parameter's value for one 6-DOF run: the preset, then the scenario and the
    controller, then `overrides`, each checked against its spec."""
    check_preset(preset)
    scenarios = {**SIXDOF_SCENARIOS, **SIXDOF_OFFLINE_SCENARIOS}
    if scenario not in scenarios:
        raise ParamError(
            f"scenario={scenario!r} is unknown in 6 DOF: allowed {', '.join(scenarios)}"
        )
    if controller not in SIXDOF_CONTROLLERS:
        raise ParamError(
            f"controller={controller!r} is unknown in 6 DOF: allowed "
            f"{', '.join(SIXDOF_CONTROLLERS)} (the x axis's modes with the TD estimator)"
        )
    names = {"preset": preset, "scenario": scenario, "controller": controller}
    return SIXDOF_PARAMS_ALL.case(
        preset, names, {**scenarios[scenario], **SIXDOF_CONTROLLERS[controller]}, overrides
    )


@dataclass
class SixDofResult:
    """One 6-DOF run: its settings, every step's series (numpy arrays, one row per step)
    and the verdicts.

    ``pose`` and ``measured`` (n, 5): true and measured x, y, z [m], pitch, yaw [rad];
    ``roll`` (n) [rad] and ``roll_rate`` [rad/s] (free); ``currents``, ``voltages`` (n, 10);
    ``loads`` (n, 5): f_d along -x, F_y, F_z [N], M_pitch, M_yaw [N m]; ``estimates`` (n, 5);
    ``demand`` and ``achieved`` (n, 5) of the allocation; ``unmet`` (n) its flags."""

    settings: dict[str, object]
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    roll: np.ndarray = field(default_factory=lambda: np.zeros(0))
    roll_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    currents: np.ndarray = field(default_factory=lambda: np.zeros((0, COILS)))
    voltages: np.ndarray = field(default_factory=lambda: np.zeros((0, COILS)))
    loads: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    estimates: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    demand: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    achieved: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    unmet: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    held_in_gap: bool = True
    pinned_coils: tuple[int, ...] = ()
    condition_number_max: float = math.nan
    table_nodes: int = 0
    spectral_radius: float = math.nan
    axis_spectral_radius: dict[str, float] = field(default_factory=dict)
    stability: str | None = None
    safe_outputs: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    final_pose: tuple[float, ...] = ()

    def lost(self) -> str | None:
        """Why the loop did not hold the rod, naming how and when (None: held): it left
        the gap along x, reached the lateral stop, its state is not finite, or coils sat
        at their chopper limit for PINNED_S (the loop had lost authority)."""
        if self.held_in_gap:
            return None
        dt = _number(self.settings["control_period"])
        end = len(self.t) * dt
        if self.pinned_coils:
            coils = ", ".join(str(c) for c in self.pinned_coils)
            return (
                f"coil(s) {coils} sat at the chopper limit ({_number(self.settings['u_max']):g}"
                f" V) for {PINNED_S:g} s until t = {end:.4g} s: the loop lost its authority"
            )
        pose = self.final_pose
        if len(pose) != 5 or not all(math.isfinite(v) for v in pose):
            return f"the rod's state was not finite at t = {end:.4g} s"
        gap = _number(self.settings["coil_distance"])
        x, y, z = pose[:3]
        if not 0.0 < x < gap:
            return (
                f"the rod left the gap along x at t = {end:.4g} s (x = {x:.4g} m, "
                f"gap (0, {gap:g}) m)"
            )
        stop = _number(self.settings["lateral_stop"])
        return (
            f"the rod reached the lateral stop at t = {end:.4g} s ({math.hypot(y, z) * 1e3:.3g} mm "
            f"from the x axis, stop {stop * 1e3:g} mm; y = {y * 1e3:.3g} mm, z = {z * 1e3:.3g} mm)"
        )

    @property
    def targets(self) -> list[float]:
        """The controller's targets (x, y, z, pitch, yaw)."""
        names = ("target", "target_y", "target_z", "target_pitch", "target_yaw")
        return [_number(self.settings[k]) for k in names]

    def metrics(self) -> dict[str, object]:
        """Today's x-axis metrics at the top level (msbs.analysis.metrics, coil 0's voltage
        as the x pair's), ``axes`` (per axis: swing, max and rms deviation in mm or mrad,
        held_in_gap, and the largest of its coils' voltage rms and saturated fraction),
        ``condition_number_max``, the allocation's unmet fraction and the verdicts."""
        s = self.settings
        dt = _number(s["control_period"])
        u_max = _number(s["u_max"])
        targets = self.targets
        compensated = s.get("compensation") != "none"
        out = metrics.compute(
            self.t,
            self.pose[:, 0],
            targets[0],
            self.loads[:, 0],
            self.estimates[:, 0] if compensated else None,
            voltage=self.voltages[:, 0],
            u_max=u_max,
            dt=dt,
        )
        axes: dict[str, dict[str, object]] = {}
        for j, name in enumerate(AXES):
            unit = "mm" if j < 3 else "mrad"
            m = metrics.compute(self.t, self.pose[:, j], targets[j], self.loads[:, j], None)
            entry: dict[str, object] = {
                f"swing_{unit}": m["swing_mm"],
                f"max_dev_{unit}": m["max_dev_mm"],
                f"rms_dev_{unit}": m["rms_dev_mm"],
                "held_in_gap": self.held_in_gap
                and not any(c in self.pinned_coils for c in AXIS_COILS[name]),
            }
            best: dict[str, object] = {}
            for c in AXIS_COILS[name]:
                e = metrics.compute(
                    self.t,
                    self.pose[:, j],
                    targets[j],
                    self.loads[:, j],
                    None,
                    voltage=self.voltages[:, c],
                    u_max=u_max,
                    dt=dt,
                )
                v = e["voltage_rms_V"]
                top = best.get("voltage_rms_V")
                if isinstance(v, float) and (not isinstance(top, float) or v >= top):
                    best = {
                        "coil": c,
                        "voltage_rms_V": v,
                        "saturated_fraction": e["saturated_fraction"],
                    }
            entry.update(best or {"coil": None, "voltage_rms_V": None, "saturated_fraction": None})
            axes[name] = entry
        out["axes"] = axes
        out["roll"] = {
            "controlled": False,
            "final_rad": float(self.roll[-1]) if self.roll.size else None,
            "rate_max_rad_s": float(np.abs(self.roll_rate).max()) if self.roll.size else None,
        }
        out["condition_number_max"] = self.condition_number_max
        out["allocation_unmet_fraction"] = float(np.mean(self.unmet)) if self.unmet.size else None
        out["safe_outputs"] = self.safe_outputs
        out["table_nodes"] = self.table_nodes
        checked = not math.isnan(self.spectral_radius)  # simulate_6dof(check=False): None
        out["small_signal_stable"] = self.spectral_radius < 1.0 if checked else None
        out["spectral_radius"] = self.spectral_radius
        out["axis_spectral_radius"] = dict(self.axis_spectral_radius)
        out["held_in_gap"] = self.held_in_gap
        n = len(self.t)
        out["sim_s"] = n * dt
        out["wall_s"] = self.wall_s
        out["real_time_factor"] = n * dt / self.wall_s if self.wall_s > 0.0 else None
        # The loop's CPU time: what compares across runs on a shared machine.
        out["cpu_s"] = self.cpu_s
        out["real_time_factor_cpu"] = n * dt / self.cpu_s if self.cpu_s > 0.0 else None
        if s.get("support", "none") != "none":
            out["liftoff"] = self._liftoff()
        return out

    def _liftoff(self) -> dict[str, object]:
        """The lift-off figures (msbs.sixdof.support.liftoff_metrics) of this run."""
        plant = SixDofSettings.from_values(self.settings)
        m = plant.model
        support = Support(
            SupportSettings.from_values(self.settings),
            m.rod_radius,
            m.rod_length,
            m.mass,
            float(inertia(m)[1]),
            float(hover_pose(plant)[0]),
            plant.control_period,
        )
        return liftoff_metrics(self.settings, support, self.t, self.pose, self.voltages)


def simulate_6dof(
    values: Mapping[str, object], duration: float, *, check: bool = True
) -> SixDofResult:
    """Run the 6-DOF loop of `values` (settings_6dof) for `duration` s: `SixDofLoop.step`
    (msbs.sixdof.step: msbs.loop.step's period with vectors) once per control period,
    every period kept. `check`: also linearise the loop about hover (SixDofClosedLoop) for
    the small-signal verdict."""
    dt = SixDofSettings.from_values(values).control_period
    steps = check_duration(duration, dt)
    loop = SixDofLoop.from_values(values)
    plant = loop.plant
    res = SixDofResult(dict(values))
    wall0, cpu0 = time.perf_counter(), time.process_time()
    rec, periods, pinned = _run(loop, steps)
    res.wall_s = time.perf_counter() - wall0
    res.cpu_s = time.process_time() - cpu0
    _fill(res, plant, rec, periods)
    limit = round(PINNED_S / dt)
    res.pinned_coils = tuple(int(c) for c in np.flatnonzero(pinned >= limit))
    res.held_in_gap = plant.in_gap and not res.pinned_coils and bool(np.all(np.isfinite(plant.r)))
    res.final_pose = plant.pose
    res.condition_number_max = plant.table.condition_max
    res.table_nodes = plant.table.nodes
    res.safe_outputs = loop.controls.controller.counts["safe_outputs"]
    if check:
        ctl_s = loop.controls.controller.settings
        cl = SixDofClosedLoop(plant.settings, EstimatorSettings.from_values(values), ctl_s)
        res.spectral_radius = cl.spectral_radius()
        res.axis_spectral_radius = cl.axis_spectral_radius()
        res.stability = cl.check()
    return res


def _run(loop: SixDofLoop, steps: int) -> tuple[bytearray, int, np.ndarray]:
    """Step `loop` up to `steps` periods with its own loads (stopping when the rod leaves
    the gap or a coil sits at its chopper limit for PINNED_S): every period's values in
    one flat buffer of doubles (its columns: _COLUMNS), the number of periods run, and
    each coil's count of periods at the limit.

    No per-step containers are kept, so the loop's memory is reused and the cyclic GC has
    nothing to scan (a list per series and step cost ~20 us per step in a 10 s run); one
    struct.pack_into per period writes its 59 doubles (1.1 us, where array.extend of the
    eleven series cost 4.3 us)."""
    plant = loop.plant
    loads = loop.loads
    if loads is None:
        raise ValueError("simulate_6dof: the loop needs its loads")
    dt = plant.dt
    row = struct.Struct(f"={_WIDTH}d")
    buf = bytearray(row.size * steps)
    pack = row.pack_into
    size = row.size
    step = loop.step
    load_at = loads.axes
    u_max = plant.coils.u_max
    pinned = np.zeros(COILS, dtype=np.int64)
    pinning = False
    limit = round(PINNED_S / dt)
    k = 0
    while k < steps:
        s = step(load_at(k * dt))
        c = s.command
        # The columns of _COLUMNS, in order.
        pack(
            buf,
            k * size,
            s.t,
            *s.pose,
            *s.y,
            *s.q,
            *s.L,
            *s.currents,
            *c.voltages,
            *s.loads,
            *s.f_hat,
            *c.demand,
            *c.achieved,
            1.0 if c.unmet else 0.0,
        )
        k += 1
        if not plant.in_gap:
            break
        # Only a limited allocation puts a coil at its chopper limit.
        if c.saturated or pinning:
            pinned = np.where(np.abs(np.array(c.voltages)) >= u_max, pinned + 1, 0)
            pinning = bool(pinned.any())
            if pinned.max() >= limit:
                break
    return buf, k, pinned


def _fill(res: SixDofResult, plant: LoopPlant, rec: bytearray, periods: int) -> None:
    """The run's series into `res` from the flat buffer of `_run` (`periods` rows)."""
    table = np.frombuffer(rec, dtype=np.float64, count=periods * _WIDTH).reshape(-1, _WIDTH)
    cols = {}
    k = 0
    for name, width in _COLUMNS:
        cols[name] = table[:, k : k + width]
        k += width
    res.t = cols["t"][:, 0].copy()
    res.pose = cols["pose"].copy()
    res.measured = cols["measured"].copy()
    res.roll, res.roll_rate = plant.roll_of(cols["q"], cols["L"])
    res.currents = cols["currents"].copy()
    res.voltages = cols["voltages"].copy()
    res.loads = cols["loads"].copy()
    res.estimates = cols["estimates"].copy()
    res.demand = cols["demand"].copy()
    res.achieved = cols["achieved"].copy()
    res.unmet = cols["unmet"][:, 0] > 0.5
