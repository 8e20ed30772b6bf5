"""The 6-DOF controller: a double loop per axis, position -> force or torque demand ->
allocation -> a current loop per coil, with the paper's DFCF on x (docs/model-6dof.md,
Sections 11-12).

Every cycle, from the measured pose (x, y, z, pitch, yaw), the ten measured coil currents
and the estimates of sample k-1:

1. **x**: the one-axis DfcfController itself (msbs.control.dfcf, its DoubleLoop of Eq.
   16 and the compensation of Eq. 25, with the gains, limits, safe output and refusals of
   the one-axis loop) on the measured x and the x coils' mean current. Its current
   reference i_ref is the x pair's current; the voltage-mode compensation u_c = s k_m f_hat
   is the current i_c = u_c / k_c through the x coils' current loop (the same voltage:
   k_c (i_ref + i_c - I) + r_hat I = k_c (i_ref - I) + r_hat I + u_c). The x demand is the
   force that current makes in the x pair at the measured pose:
   F_x* = (K5[x, 0] + K5[x, 9]) (i_ref + i_c), so when coils 0 and 9 carry F_x (the
   allocation's weights see to it) each gets exactly the one-axis loop's current and
   voltage.
2. **y, z, pitch, yaw**: a PID each (AxisLoop: the DoubleLoop's position law in force or
   torque units, the derivative on the low-passed measured velocity, conditional
   integration), z with the weight m g fed forward, plus estimate_gain times the load
   estimate where estimate_axes has one. That term is refused (this cycle runs that axis
   on its PID alone) when it is not finite or beyond the coils' authority on its axis at
   hover (msbs.sixdof.wrench.WrenchModel.authority: the largest force or torque on that
   axis alone the minimum-norm currents give within the current limits), as x refuses a
   compensation beyond its bound: an estimate no coil current can answer is a broken or
   forged one, and following it would only drive the coils to their limits.
3. **allocation** (msbs.sixdof.allocation): K5 at the measured pose, the
   currents within each coil's current limit and voltage headroom, and the flag when the
   demand cannot be met (the axes it misses then hold their integrators).
4. **current loops**: u_k = k_c,k (I*_k - I_k) + r_hat,k I_k, |u_k| <= u_max; k_c and
   r_hat of the x coils are the one-axis loop's, of coils 1-8 lateral_k_c, lateral_r_hat.

An invalid sample on any axis or coil, an x outside the gap or the e-stop give the safe
output: 0 V on every coil and the state frozen, as the one-axis loop (a dropout of a few
periods costs the coils a few % of their current: L/R is 36-96 ms).

``counts`` counts the cycles with a refused compensation (x's, by its DfcfController, or
a lateral one) and the x positions refused outside the gap; ``refusal`` names the last
refusal in words.

``SixDofController(SixDofControllerSettings.from_table("paper-sim"))``;
``update(pose, currents, estimates, pose_valid, currents_valid)`` answers sample k.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from msbs.control.dfcf import (
    COMPENSATION_REFUSED,
    OUT_OF_RANGE,
    STATUS_ESTOP,
    STATUS_OK,
    ControllerSettings,
    DfcfController,
)
from msbs.control.params import CONTROLLER_PARAMS
from msbs.estimation.params import ESTIMATOR_PARAMS
from msbs.filters import LowPass
from msbs.params import ParamError, ParamTable, Settings
from msbs.sixdof.allocation import Allocation, AllocationTable, Allocator
from msbs.sixdof.coils import COILS, coil_set
from msbs.sixdof.control_params import SIXDOF_CONTROL_PARAMS, SIXDOF_ESTIMATE_AXES
from msbs.sixdof.params import SIXDOF_TABLE, SixDofSettings
from msbs.sixdof.pose import axis_from_angles
from msbs.sixdof.sensor import POSE_AXES
from msbs.sixdof.table import (
    WRENCH_TABLE_PARAMS,
    WrenchTable,
    WrenchTableSettings,
    hover_pose,
)
from msbs.sixdof.wrench import WrenchModel

if TYPE_CHECKING:
    from msbs.sixdof.support import LiftReference

__all__ = [
    "AXES",
    "SIXDOF_CONTROLLER_TABLE",
    "AxisLoop",
    "SixDofCommand",
    "SixDofController",
    "SixDofControllerSettings",
]

FloatArray = NDArray[np.float64]

AXES = POSE_AXES
X_COILS = (0, COILS - 1)

# Everything the 6-DOF controller reads: the one-axis controller's parameters (x), the
# estimator's (only r0 ... estimate_window matter here, and the TD's in SixDofEstimator),
# its model of the coils and rod, its K table and its own.
SIXDOF_CONTROLLER_TABLE = ParamTable.union(
    CONTROLLER_PARAMS, SIXDOF_TABLE, WRENCH_TABLE_PARAMS, SIXDOF_CONTROL_PARAMS
)


@dataclass(frozen=True, slots=True)
class SixDofControllerSettings(Settings):
    """Everything a SixDofController is built from (SIXDOF_CONTROLLER_TABLE): the x axis's
    one-axis ``x`` (ControllerSettings: gains, compensation, k_m, ...), the controller's
    model of the coils and rod ``model`` (SixDofSettings), its K ``table`` spacing, the
    other axes' targets and gains, the lateral current loops and the allocation's
    weighting and tolerance (msbs.sixdof.control_params)."""

    TABLE: ClassVar[ParamTable] = SIXDOF_CONTROLLER_TABLE
    x: ControllerSettings
    model: SixDofSettings
    table: WrenchTableSettings
    target_y: float
    target_z: float
    target_pitch: float
    target_yaw: float
    lateral_k_p: float
    lateral_k_i: float
    lateral_k_d: float
    angle_k_p: float
    angle_k_i: float
    angle_k_d: float
    lateral_k_c: float
    lateral_r_hat: float
    estimate_axes: str
    estimate_gain: float
    allocation_lateral_weight: float
    allocation_tolerance: float


# The whole loop's table (the estimator's parameters too): what simulate_6dof resolves.
SIXDOF_LOOP_CONTROL_TABLE = ParamTable.union(SIXDOF_CONTROLLER_TABLE, ESTIMATOR_PARAMS)


class AxisLoop:
    """The position loop of one axis in force or torque units: demand = k_p e + k_i int e
    dt - k_d v_hat, e = target - y, v_hat the measured velocity low-passed at `cutoff` [Hz]
    (as the DoubleLoop's); ``update(y, hold)`` skips the integration when `hold` (the last
    allocation missed this axis's demand in the error's direction)."""

    __slots__ = ("dt", "integral", "k_d", "k_i", "k_p", "target", "vel", "y_prev")

    def __init__(
        self, target: float, k_p: float, k_i: float, k_d: float, cutoff: float, dt: float
    ) -> None:
        self.target = target
        self.k_p = k_p
        self.k_i = k_i
        self.k_d = k_d
        self.dt = dt
        self.vel = LowPass(cutoff, dt)
        self.integral = 0.0
        self.y_prev = math.nan

    def restart(self) -> None:
        """Forget the velocity history (after the safe output); keep the integral."""
        self.y_prev = math.nan
        self.vel.primed = False

    def update(self, y: float, hold: bool = False) -> float:
        """One step from the measured `y`; returns the demand [N or N m]."""
        e = self.target - y
        yp = self.y_prev
        raw = (y - yp) / self.dt if yp == yp else 0.0  # yp is NaN after a restart
        vel = self.vel  # LowPass.update, inlined: four loops every cycle
        if vel.primed:
            v = vel.y = vel.a * vel.y + (1.0 - vel.a) * raw
        else:
            vel.reset(raw)
            v = raw
        self.y_prev = y
        out = self.k_p * e + self.k_i * self.integral - self.k_d * v
        if not hold:
            self.integral += e * self.dt
        return out


@dataclass(slots=True)
class SixDofCommand:
    """One cycle's output: the coil voltages [V] (10) and what went into them: the current
    references [A] (10), the wrench demanded (5: N, N m) and allocated, whether the demand
    was unmet, the compensation per axis [N, N m], whether it is the safe output, and the
    status (STATUS_* of msbs.control.dfcf). The controller reuses one: copy to keep."""

    voltages: list[float] = field(default_factory=lambda: [0.0] * COILS)
    current_refs: list[float] = field(default_factory=lambda: [0.0] * COILS)
    demand: list[float] = field(default_factory=lambda: [0.0] * 5)
    achieved: list[float] = field(default_factory=lambda: [0.0] * 5)
    compensation: list[float] = field(default_factory=lambda: [0.0] * 5)
    unmet: bool = False
    saturated: bool = False
    safe_output: bool = True
    status: int = STATUS_OK


class SixDofController:
    """The 6-DOF controller (module docstring). `table` is the controller's K table
    (built from its model when not given; a simulator may share the plant's when the
    models are equal).

    ``counts`` counts the unmet demands, the safe outputs and the refusals (module
    docstring), ``refusal`` names the last; ``x`` is the x axis's DfcfController."""

    def __init__(
        self, settings: SixDofControllerSettings, table: WrenchTable | None = None
    ) -> None:
        xs = settings.x
        if xs.identification.excitation != "none":
            raise ParamError(
                f"excitation={xs.identification.excitation!r}: the 6-DOF loop takes no "
                "identification signal (msbs identify runs the one-axis loop)"
            )
        if xs.compensation == "voltage" and xs.gains.k_c <= 0.0:
            raise ParamError(
                "k_c=0 with compensation=voltage: the 6-DOF loop passes the voltage-mode "
                "compensation through the x coils' current loop, which needs k_c > 0"
            )
        if settings.estimate_axes not in SIXDOF_ESTIMATE_AXES:
            raise ParamError(f"estimate_axes={settings.estimate_axes!r} is unknown")
        self.settings = settings
        coils = coil_set(settings.model)
        wm = WrenchModel(coils, settings.model.model)
        self.table = table or WrenchTable(wm, hover_pose(settings.model), settings.table)
        # The 6-DOF loop answers an invalid sample with its own safe output on every coil
        # (it holds no ten-coil command yet): its x controller must not hold one of its own.
        self.x = DfcfController(dataclasses.replace(xs, input_hold=0.0))
        dt = xs.control_period
        cut = xs.gains.d_cutoff
        s = settings
        self.loops = (
            AxisLoop(s.target_y, s.lateral_k_p, s.lateral_k_i, s.lateral_k_d, cut, dt),
            AxisLoop(s.target_z, s.lateral_k_p, s.lateral_k_i, s.lateral_k_d, cut, dt),
            AxisLoop(s.target_pitch, s.angle_k_p, s.angle_k_i, s.angle_k_d, cut, dt),
            AxisLoop(s.target_yaw, s.angle_k_p, s.angle_k_i, s.angle_k_d, cut, dt),
        )
        self.weight = settings.model.model.mass * settings.model.gravity
        lateral = np.array([k not in X_COILS for k in range(COILS)])
        self.allocator = Allocator(
            np.where(lateral, s.allocation_lateral_weight, 1.0),
            coils.i_max,
            np.minimum(coils.u_max, xs.gains.u_max),
            np.where(lateral, s.lateral_k_c, xs.gains.k_c),
            np.where(lateral, s.lateral_r_hat, xs.gains.r_hat),
            wm.half,
            s.allocation_tolerance,
        )
        self.alloc_table = AllocationTable(
            self.table, self.allocator.inv_w, self.allocator.k_c, self.allocator.r_hat
        )
        est = SIXDOF_ESTIMATE_AXES[s.estimate_axes]
        self.est_gain = [s.estimate_gain if (a in est and a > 0) else 0.0 for a in range(5)]
        self._lateral_gain = any(self.est_gain[1:])  # else the lateral extras are all 0.0
        # A lateral estimate term beyond the coils' authority on its axis is refused.
        hover = hover_pose(settings.model)
        self.comp_bound: list[float] = wm.authority(
            hover[:3], axis_from_angles(float(hover[3]), float(hover[4]))
        ).tolist()
        self.cmd = SixDofCommand()
        self.estopped = False
        self._was_safe = True
        self._hold = [False] * 5
        self._held = False
        self.counts = {
            "unmet_demands": 0,
            "safe_outputs": 0,
            COMPENSATION_REFUSED: 0,
            OUT_OF_RANGE: 0,
        }
        self.refusal = ""
        self._x_out_of_range = 0  # the x controller's count at the last look
        self.last: Allocation | None = None
        # The lift-off reference (msbs.sixdof.support), None when the rod starts held.
        self.reference: LiftReference | None = None

    def _refuse_lateral(
        self, terms: list[float], estimates: Sequence[float], counted: bool
    ) -> list[float]:
        """The lateral estimate terms with those beyond the axis's bound (or not finite)
        set to 0.0, counted (once a cycle: not again if x's refusal was, `counted`) and
        named in ``refusal``."""
        for j, term in enumerate(terms, start=1):
            bound = self.comp_bound[j]
            if not -bound <= term <= bound:
                terms[j - 1] = 0.0
                unit = "N" if j < 3 else "N m"
                self.refusal = (
                    f"{AXES[j]} compensation {term:.4g} {unit} (estimate {estimates[j]:.4g} "
                    f"{unit}) beyond the coils' {bound:.3g} {unit} authority on {AXES[j]}: "
                    "not applied"
                    if math.isfinite(term)
                    else f"non-finite {AXES[j]} estimate {estimates[j]!r}: no compensation"
                )
        if not counted:
            self.counts[COMPENSATION_REFUSED] += 1
        return terms

    def estop(self) -> None:
        """Latch the e-stop: 0 V from the next update until `rearm`."""
        self.estopped = True

    def rearm(self) -> None:
        """Clear the e-stop latch."""
        self.estopped = False

    def safe(self, status: int) -> SixDofCommand:
        """0 V on every coil with the reason; every loop's state stays frozen."""
        c = self.cmd
        c.voltages = [0.0] * COILS
        c.current_refs = [0.0] * COILS
        c.compensation = [0.0] * 5
        c.unmet = False
        c.saturated = False
        c.safe_output = True
        c.status = status
        self._was_safe = True
        self.counts["safe_outputs"] += 1
        return c

    def update(
        self,
        pose: Sequence[float],
        currents: Sequence[float],
        estimates: Sequence[float] = (0.0,) * 5,
        pose_valid: Sequence[bool] = (True,) * 5,
        currents_valid: bool = True,
    ) -> SixDofCommand:
        """Answer sample k: the measured `pose` (x, y, z [m], pitch, yaw [rad]), the coil
        `currents` [A] (10), the freshest `estimates` (5; of sample k-1: on x the paper's
        f_d_hat [N]) and the samples' validity. Returns the (reused) SixDofCommand."""
        ref = self.reference
        ff = None if ref is None else ref.step(pose, pose_valid)  # every sample counts
        if self.estopped:
            return self.safe(STATUS_ESTOP)
        ok = currents_valid and all(pose_valid)
        i_x = 0.5 * (float(currents[0]) + float(currents[COILS - 1]))
        xc = self.x.update(pose[0], i_x, estimates[0], ok, ok)
        if xc.compensation_refused:
            self.counts[COMPENSATION_REFUSED] += 1
            self.refusal = self.x.refusal
        if xc.safe_output:  # an invalid sample (ok is False) is always refused here
            oor = self.x.counts[OUT_OF_RANGE]
            if oor != self._x_out_of_range:  # x refused a position outside the gap
                self.counts[OUT_OF_RANGE] += oor - self._x_out_of_range
                self._x_out_of_range = oor
                self.refusal = self.x.refusal
            return self.safe(xc.status)
        if self._was_safe:
            for lp in self.loops:
                lp.restart()
            self._was_safe = False
        node, d = self.table.locate(pose)
        pp, gx = self.alloc_table.entry(node)
        i_total = xc.current_reference
        if self.x.mode == "voltage":
            i_total += xc.compensation / self.x.loop.k_c
        hold = self._hold
        comp = self.cmd.compensation
        comp[0] = xc.compensation
        # The x pair's force per ampere at the measured pose (Eq. 21 on its two columns).
        g = gx[0] + d[0] * gx[1] + d[1] * gx[2] + d[2] * gx[3] + d[3] * gx[4] + d[4] * gx[5]
        # The four lateral loops written out, in their order (a loop with enumerate and the
        # gains' lists cost ~0.7 us a cycle); an axis without an estimate gain adds 0.0.
        if self._lateral_gain:
            gain = self.est_gain
            e1, e2, e3, e4 = (gain[j] * estimates[j] if gain[j] else 0.0 for j in range(1, 5))
            b = self.comp_bound  # a NaN fails every comparison, so it is refused too
            if (
                not (-b[1] <= e1 <= b[1] and -b[2] <= e2 <= b[2] and -b[3] <= e3 <= b[3])
                or not -b[4] <= e4 <= b[4]
            ):
                e1, e2, e3, e4 = self._refuse_lateral(
                    [e1, e2, e3, e4], estimates, xc.compensation_refused
                )
        else:
            e1 = e2 = e3 = e4 = 0.0
        comp[1] = e1
        comp[2] = e2
        comp[3] = e3
        comp[4] = e4
        ly, lz, lp, lw = self.loops
        demand = [
            g * i_total,
            ly.update(pose[1], hold[1]) + e1,
            lz.update(pose[2], hold[2]) + e2 + self.weight,
            lp.update(pose[3], hold[3]) + e3,
            lw.update(pose[4], hold[4]) + e4,
        ]
        if ff is not None:  # the lift reference's feed-forward (y, z, pitch, yaw)
            for j in range(4):
                demand[j + 1] += ff[j]
        cur = currents if isinstance(currents, list) else list(currents)
        fast = self.allocator.fast(pp, demand, d, cur)
        c = self.cmd
        if fast is not None:
            c.current_refs, c.voltages = fast
            c.demand = c.achieved = demand
            c.unmet = c.saturated = False
            if self._held:
                hold[:] = [False] * 5
                self._held = False
        else:
            alloc = self.allocator.solve(self.table.reduced(pose), np.array(demand), np.array(cur))
            self.last = alloc
            c.current_refs = alloc.currents.tolist()
            c.voltages = alloc.voltages.tolist()
            c.demand = demand
            c.achieved = alloc.achieved.tolist()
            c.unmet = alloc.unmet
            c.saturated = alloc.limited
            if alloc.unmet:
                self.counts["unmet_demands"] += 1
                # Hold each axis's integrator whose demand was cut the way its error pushes.
                res = alloc.residual.tolist()
                for j, lp in enumerate(self.loops, start=1):
                    hold[j] = res[j] * (lp.target - pose[j]) < 0.0
                self._held = True
            elif self._held:
                hold[:] = [False] * 5
                self._held = False
        c.safe_output = False
        c.status = STATUS_OK
        return c
