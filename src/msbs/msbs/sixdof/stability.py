"""The whole 6-DOF loop linearised about hover, and the check that refuses gains or a coil
geometry that would make any axis unstable (docs/model-6dof.md, Section 12).

As msbs.loop.stability does for the x axis: the sampled closed loop of the very step
functions that run (the loop's plant, msbs.sixdof.loop_plant; the estimator; the
controller with its allocation and current loops; the estimate one sample late) is put at
rest at the controller's target pose with the currents that hold the weight, run one
control period with each state perturbed in turn, and the finite differences give the
Jacobian A of the one-step map, the input matrix B of the five loads (f_d along -x, F_y,
F_z, M_pitch, M_yaw) and C picking the pose. The loop is stable when every eigenvalue of A
lies inside the unit circle. The sensors enter noise-free, as in the one-axis check.

State: the rod's x, y, z, velocity, pitch, yaw and body rates about its y and z axes, the
ten coil currents; each axis loop's integral, last position and filtered velocity; the held
estimates and the estimators' TD states. Roll and its rate are left out: no field torques
roll and nothing depends on it (docs Section 4), so it decouples with the eigenvalues 1
(the angle) and exp(-c_roll T_s / J_xx) (the rate), a free axis rather than an unstable one.

Each eigenvalue is attributed to the axis whose states take the largest part in its mode
(the participation factors |l_k r_k| of its left and right eigenvectors, which do not
depend on the states' units; Perez-Arriaga, Verghese and Schweppe, IEEE Trans. PAS 101,
1982), so the check names the axis that would go unstable, and `axis_spectral_radius`
gives each axis's largest |eigenvalue|. `check` also refuses a geometry whose K is badly
conditioned in the working volume (msbs.sixdof.wrench.check_layout) and a target the
rod cannot reach.
"""

from __future__ import annotations

import functools
import math
from typing import Final

import numpy as np
from numpy.typing import NDArray

from msbs.estimation.estimators import EstimatorSettings
from msbs.params import ParamError
from msbs.sixdof.control_params import SIXDOF_ESTIMATE_AXES
from msbs.sixdof.controller import AXES, SixDofController, SixDofControllerSettings
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import quat_from_angles, rod_frame
from msbs.sixdof.table import WrenchTableSettings
from msbs.sixdof.wrench import check_layout

__all__ = ["COIL_GROUP", "SixDofClosedLoop"]

FloatArray = NDArray[np.float64]

COIL_GROUP: Final = "coil currents"
_EPS = 1e-9  # state perturbation (SI units), as the one-axis check's
_EPS_LOAD = 1e-6  # load perturbation [N, N m]


class _Loop:
    """Plant, estimator and controller in the loop's timing, at rest at the target."""

    def __init__(
        self,
        plant: SixDofSettings,
        estimator: EstimatorSettings,
        controller: SixDofControllerSettings,
        table: WrenchTableSettings,
    ) -> None:
        self.plant = LoopPlant(plant, table_settings=table)
        same = controller.model == plant and controller.table == table
        self.ctl = SixDofController(controller, self.plant.table if same else None)
        axes = SIXDOF_ESTIMATE_AXES[controller.estimate_axes]
        self.est = SixDofEstimator(estimator, controller.model, self.ctl.table, axes)
        c = controller
        self.target = [c.x.gains.target, c.target_y, c.target_z, c.target_pitch, c.target_yaw]
        self.plant.reset(np.array(self.target[:3]), quat_from_angles(*self.target[3:]))
        # The currents that hold the weight at the target (the allocation's own answer).
        weight = c.model.model.mass * c.model.gravity
        k5 = self.ctl.table.reduced(self.target)
        hold = self.ctl.allocator.solve(k5, np.array([0.0, 0.0, weight, 0.0, 0.0]), np.zeros(10))
        self.plant.i = hold.currents.copy()
        self.f_hat: list[float] = [0.0] * 5
        self.load = [0.0] * 5

    def step(self) -> None:
        p = self.plant
        pose = list(p.pose)
        cmd = self.ctl.update(pose, p.currents, self.f_hat)
        self.f_hat = list(self.est.update(pose, p.currents))
        f = self.load
        force = np.array([-f[0], f[1], f[2]]) if any(f[:3]) else None
        torque = None
        if f[3] or f[4]:
            pa, ya = rod_frame(p.e)
            torque = f[3] * pa + f[4] * ya
        p.step(cmd.voltages, force, torque)

    def groups(self) -> list[str]:
        """The axis (or COIL_GROUP) of each state, in `state()`'s order."""
        out = ["x", "y", "z", "x", "y", "z", "pitch", "yaw", "pitch", "yaw"]
        out += [COIL_GROUP] * 10
        out += ["x"] * 3
        for name in AXES[1:]:
            out += [name] * 3
        for a in self.est.chains:
            out += [AXES[a]] * 4
        return out

    def state(self) -> list[float]:
        """Every dynamic state (module docstring), as floats."""
        p = self.plant
        pose = p.pose
        v: list[float] = p.v.tolist()
        w: list[float] = p.w.tolist()
        out = [*pose[:3], *v, pose[3], pose[4], w[1], w[2], *p.currents]
        loop = self.ctl.x.loop
        out += [loop.integral, loop.y_prev, loop.vel.y]
        for lp in self.ctl.loops:
            out += [lp.integral, lp.y_prev, lp.vel.y]
        for a, ch in self.est.chains.items():
            out += [self.f_hat[a], ch.td.x1, ch.td.x2, ch.accel.y]
        return out

    def restore(self, x: list[float]) -> None:
        """Put every state back to `x` (state()'s order)."""
        p = self.plant
        p.r = np.array(x[0:3])
        p.v = np.array(x[3:6])
        p.q = quat_from_angles(x[6], x[7])
        p.w = np.array([0.0, x[8], x[9]])
        p.i = np.array(x[10:20])
        loop = self.ctl.x.loop
        loop.integral, loop.y_prev, loop.vel.y = x[20:23]
        k = 23
        for lp in self.ctl.loops:
            lp.integral, lp.y_prev, lp.vel.y = x[k : k + 3]
            k += 3
        for a, ch in self.est.chains.items():
            self.f_hat[a], ch.td.x1, ch.td.x2, ch.accel.y = x[k : k + 4]
            k += 4


@functools.lru_cache(maxsize=16)
def _layout_reason(model: SixDofSettings) -> str | None:
    """check_layout's refusal for `model`, or None (kept: 50-70 ms of exact K over the
    working volume, the same for every run of one layout)."""
    try:
        check_layout(model)
    except ParamError as exc:
        return str(exc)
    return None


class SixDofClosedLoop:
    """The sampled 6-DOF loop linearised at the controller's target (module docstring):
    ``state_space()`` (A, B, C), ``eigenvalues()``, ``spectral_radius()``,
    ``axis_spectral_radius()`` and ``check()``. Computed once, on first use."""

    def __init__(
        self,
        plant: SixDofSettings,
        estimator: EstimatorSettings,
        controller: SixDofControllerSettings,
        table: WrenchTableSettings | None = None,
    ) -> None:
        self.plant = plant
        self.estimator = estimator
        self.controller = controller
        self.table = table or controller.table
        self._model: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._groups: list[str] = []
        self._eig: tuple[FloatArray, list[str]] | None = None

    def state_space(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(A, B, C): x(k+1) = A x(k) + B w(k), pose = C x(k), w the five loads."""
        if self._model is None:
            self._model = self._linearise()
        return self._model

    def jacobian(self) -> FloatArray:
        """A: the Jacobian of the one-step map at the target."""
        return self.state_space()[0]

    def eigenvalues(self) -> FloatArray:
        """The eigenvalues of A (the loop's poles in the z-plane)."""
        return self._modes()[0]

    def spectral_radius(self) -> float:
        """The largest |eigenvalue| of A: below 1 the loop is small-signal stable."""
        return float(np.max(np.abs(self.eigenvalues())))

    def axis_spectral_radius(self) -> dict[str, float]:
        """Each axis's (and the coil currents') largest |eigenvalue| over the modes
        attributed to it (module docstring)."""
        eig, owner = self._modes()
        out = dict.fromkeys((*AXES, COIL_GROUP), 0.0)
        for lam, who in zip(eig, owner, strict=True):
            out[who] = max(out[who], float(abs(lam)))
        return out

    def check(self) -> str | None:
        """None when the geometry holds every axis, the target is reachable and the loop
        is small-signal stable; else the reason, naming the axis."""
        reason = _layout_reason(self.controller.model) or self._target_reason()
        if reason:
            return reason
        eig, owner = self._modes()
        bad = [
            (float(abs(lam)), who) for lam, who in zip(eig, owner, strict=True) if abs(lam) >= 1.0
        ]
        if bad:
            rho, who = max(bad)
            axes = sorted({w for _, w in bad})
            return (
                f"the 6-DOF loop would be unstable: the {who} axis has an eigenvalue of "
                f"|z| = {rho:.4f} >= 1 (unstable: {', '.join(axes)})"
            )
        return None

    def _target_reason(self) -> str | None:
        c = self.controller
        m = c.model.model
        half = 0.5 * m.rod_length
        x = c.x.gains.target
        if not half <= x <= m.coil_distance - half:
            return (
                f"target={x:g} m leaves no margin from the gap ends: allowed "
                f"[{half:g}, {m.coil_distance - half:g}] m"
            )
        lateral = math.hypot(c.target_y, c.target_z)
        if lateral >= c.model.lateral_stop:
            return (
                f"target (y, z) = ({c.target_y:g}, {c.target_z:g}) m lies on the lateral stop "
                f"({c.model.lateral_stop:g} m from the axis)"
            )
        return None

    def _modes(self) -> tuple[FloatArray, list[str]]:
        if self._eig is None:
            a = self.jacobian()
            eig, right = np.linalg.eig(a)
            # Left eigenvectors are the rows of the right ones' inverse: participation of
            # state k in mode i, |r_ki l_ik|.
            part = np.abs(right * np.linalg.inv(right).T)
            groups = np.array(self._groups)
            names = (*AXES, COIL_GROUP)
            owner = []
            for i in range(eig.size):
                share = [float(part[groups == g, i].sum()) for g in names]
                owner.append(names[int(np.argmax(share))])
            self._eig = (np.asarray(eig), owner)
        return self._eig

    def _linearise(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        loop = _Loop(self.plant, self.estimator, self.controller, self.table)
        for _ in range(3):  # prime the filters at the equilibrium
            loop.step()
        self._groups = loop.groups()
        x0 = loop.state()
        n = len(x0)
        rows = np.empty((n + 6, n))
        for j in range(n + 6):
            x = list(x0)
            if j < n:
                x[j] += _EPS
            loop.restore(x)
            loop.load = [0.0] * 5
            if j > n:
                loop.load[j - n - 1] = _EPS_LOAD
            loop.step()
            rows[j] = loop.state()
        f0 = rows[n]
        a = ((rows[:n] - f0) / _EPS).T
        b = ((rows[n + 1 :] - f0) / _EPS_LOAD).T
        c = np.zeros((5, n))
        for j, k in enumerate((0, 1, 2, 6, 7)):
            c[j, k] = 1.0
        return a, b, c
