"""The rod as a rigid body in six degrees of freedom, driven by ten RL coils behind their own
choppers (docs/model-6dof.md, Section 5).

State: centre of mass r [m] and velocity v [m/s] (world frame), attitude quaternion q
(body to world, msbs.sixdof.pose), body angular velocity w [rad/s], coil currents
I [A] (10). With the coils' wrench [F; tau] = K(r, e) I (msbs.sixdof.wrench) and an
external (aerodynamic) force F_ext and torque tau_ext, world frame, about the centre of
mass:

    m r'' = F + F_ext + m g,  g = (0, 0, -gravity)                       (docs Eq. 14)
    J w'  = R^T (tau + tau_ext) - w x J w - c_roll w_x e_x               (docs Eq. 15)
    q'    = q (0, w) / 2
    L_k I_k' = u_k - R_k I_k,  |u_k| <= u_max,  |I_k| <= i_max_k         (docs Eq. 19)

J is the solid cylinder of the rod's dimensions and the suspended mass, J = diag(m a1^2 / 2,
m (3 a1^2 + l1^2) / 12, the same) (docs Eq. 16). The voltages are held over a control period
(zero-order hold, as the chopper applies them) and the state advances by classical RK4 with
`substeps` substeps, the quaternion renormalised after each; each chopper clamps its
voltage, and a coil's current limit stops dI/dt from pushing |I| past it (as the x-axis
plant, msbs.plant.model).

Roll: the field exerts no torque about e (docs Section 4), so nothing holds or pushes roll.
It is left free: the only roll torque is the passive viscous ``roll_damping``, and nothing
the field does depends on the roll angle. The controller holds five degrees of freedom.

Stops: once the rod's centre leaves the gap (0 < x < d) or strays further than
``lateral_stop`` from the x axis, it rests there (v = w = 0) and ``in_gap`` goes false for
good, as the x-axis plant does; the currents go on (exact RL response). The support the
rod rests on before lift-off is not modelled here.

Sign of the external load: the x-axis plant takes f_d along -x (m x'' = F_em - f_d); here
F_ext is added as it acts, so that disturbance is F_ext = (-f_d, 0, 0).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from msbs.plant.force import PlantModel
from msbs.sixdof.coils import CoilSet, coil_set
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import angles_from_axis, rod_axis, rotation_matrix
from msbs.sixdof.wrench import WrenchModel

__all__ = ["SixDofPlant", "inertia"]

FloatArray = NDArray[np.float64]

# Layout of the state vector the integrator carries.
_R, _V, _Q, _W, _I = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, None)


def inertia(model: PlantModel) -> FloatArray:
    """(J_xx, J_yy, J_zz) [kg m^2] about the centre of mass, body frame: a solid cylinder of
    the rod's radius a1 and length l1 carrying the whole suspended mass (docs Eq. 16)."""
    m, a1, l1 = model.mass, model.rod_radius, model.rod_length
    transverse = m * (3.0 * a1 * a1 + l1 * l1) / 12.0
    return np.array([0.5 * m * a1 * a1, transverse, transverse])


class SixDofPlant:
    """The simulated rod in 6 DOF with its ten coils (docs Eqs. 14-19), RK4 with ZOH.

    ``SixDofPlant(SixDofSettings.from_table("paper-sim"))`` starts at rest at (x0, 0, 0),
    aligned with x, with no current. ``step(u, f_ext, tau_ext)`` advances one control
    period with the coil voltages ``u`` [V] (10) held; ``step_currents(i, ...)`` does the
    same with the currents held instead (an ideal current drive). State arrays: ``r``,
    ``v``, ``q``, ``w``, ``i``; ``u`` the voltages applied; step count ``k``."""

    __slots__ = (
        "J",
        "c_roll",
        "coils",
        "dt",
        "gvec",
        "h",
        "i",
        "in_gap",
        "k",
        "lateral_stop",
        "m",
        "model",
        "n",
        "q",
        "r",
        "settings",
        "u",
        "v",
        "w",
        "x_hi",
    )

    def __init__(self, settings: SixDofSettings) -> None:
        self.settings = settings
        self.coils: CoilSet = coil_set(settings)
        self.model = WrenchModel(self.coils, settings.model)
        self.m = settings.model.mass
        self.J = inertia(settings.model)
        self.gvec = np.array([0.0, 0.0, -settings.gravity])
        self.c_roll = settings.roll_damping
        self.dt = settings.control_period
        self.n = settings.substeps
        self.h = self.dt / self.n
        self.x_hi = settings.model.coil_distance
        self.lateral_stop = settings.lateral_stop
        self.reset(np.array([settings.x0, 0.0, 0.0]))

    def reset(
        self,
        r: FloatArray,
        q: FloatArray | None = None,
        v: FloatArray | None = None,
        w: FloatArray | None = None,
    ) -> None:
        """Put the rod at `r` [m] with attitude `q` (default aligned with x), velocity `v`
        [m/s] and body angular velocity `w` [rad/s] (default at rest); no current, step 0."""
        self.r = np.array(r, dtype=np.float64)
        qq = np.array([1.0, 0.0, 0.0, 0.0] if q is None else q, dtype=np.float64)
        self.q = qq / np.linalg.norm(qq)
        self.v = np.zeros(3) if v is None else np.array(v, dtype=np.float64)
        self.w = np.zeros(3) if w is None else np.array(w, dtype=np.float64)
        self.i = np.zeros(self.coils.count)
        self.u = np.zeros(self.coils.count)
        self.k = 0
        self.in_gap = self._inside(self.r)

    @property
    def t(self) -> float:
        """Simulated time k T_s [s]."""
        return self.k * self.dt

    @property
    def e(self) -> FloatArray:
        """The rod's axis (tail to head), world frame."""
        return rod_axis(self.q)

    @property
    def pitch_yaw(self) -> tuple[float, float]:
        """(pitch, yaw) [rad] of the rod's axis (msbs.sixdof.pose)."""
        return angles_from_axis(self.e)

    @property
    def em_wrench(self) -> FloatArray:
        """[F; tau] [N; N m] (6,) of the coils on the rod now (docs Eq. 9)."""
        return self.model.wrench(self.r, self.e, self.i)

    @property
    def current_limited(self) -> NDArray[np.bool_]:
        """Per coil, True while its current sits at its limit."""
        out: NDArray[np.bool_] = np.abs(self.i) >= self.coils.i_max * (1.0 - 1e-9)
        return out

    def energy(self) -> float:
        """Kinetic + gravitational + magnetic potential energy [J] (docs Eq. 4) at the
        present currents: constant while the currents are held and no load or damping acts."""
        kinetic = 0.5 * self.m * float(self.v @ self.v) + 0.5 * float(self.w @ (self.J * self.w))
        gravity = -self.m * float(self.gvec @ self.r)
        return kinetic + gravity + self.model.energy(self.r, self.e, self.i)

    def step(
        self, u: FloatArray, f_ext: FloatArray | None = None, tau_ext: FloatArray | None = None
    ) -> None:
        """Advance one control period with the coil voltages `u` [V] (10) held (each
        clamped to its chopper's u_max), an external force `f_ext` [N] and torque `tau_ext`
        [N m] (world frame, about the centre of mass; default none)."""
        uu = self._checked("coil voltages", u, self.coils.count)
        um = self.coils.u_max
        self.u = np.clip(uu, -um, um)
        self._advance(self.u, None, f_ext, tau_ext)

    def step_currents(
        self, i: FloatArray, f_ext: FloatArray | None = None, tau_ext: FloatArray | None = None
    ) -> None:
        """Advance one control period with the coil currents held at `i` [A] (10; each
        clamped to its limit): an ideal current drive, no coil dynamics."""
        ii = self._checked("coil currents", i, self.coils.count)
        im = self.coils.i_max
        self.i = np.clip(ii, -im, im)
        self.u = self.coils.resistance * self.i
        self._advance(None, self.i, f_ext, tau_ext)

    def _checked(self, what: str, value: object, n: int) -> FloatArray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (n,):
            raise ValueError(f"{what} must be {n} values, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} must be finite, got {arr!r}")
        return arr

    def _advance(
        self,
        u: FloatArray | None,
        held: FloatArray | None,
        f_ext: FloatArray | None,
        tau_ext: FloatArray | None,
    ) -> None:
        f = np.zeros(3) if f_ext is None else self._checked("external force", f_ext, 3)
        tau = np.zeros(3) if tau_ext is None else self._checked("external torque", tau_ext, 3)
        self.k += 1
        if not self.in_gap:
            if u is not None:
                self.i = self._current_only(u)
            return
        y = np.concatenate([self.r, self.v, self.q, self.w, self.i])
        h = self.h
        imax = self.coils.i_max
        for _ in range(self.n):
            k1 = self._rates(y, u, f, tau)
            k2 = self._rates(y + 0.5 * h * k1, u, f, tau)
            k3 = self._rates(y + 0.5 * h * k2, u, f, tau)
            k4 = self._rates(y + h * k3, u, f, tau)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            y[_Q] /= np.linalg.norm(y[_Q])
            y[_I] = np.clip(y[_I], -imax, imax)
        r = y[_R]
        if self._inside(r):
            self.r, self.v, self.q, self.w, self.i = r, y[_V], y[_Q], y[_W], y[_I]
            return
        # Left the gap: rest on the stop it reached, for good.
        self.in_gap = False
        if np.all(np.isfinite(r)):
            r = r.copy()
            r[0] = min(max(r[0], 0.0), self.x_hi)
            lateral = math.hypot(float(r[1]), float(r[2]))
            if lateral > self.lateral_stop:
                r[1:] *= self.lateral_stop / lateral
            self.r = r
            self.q = y[_Q] if np.all(np.isfinite(y[_Q])) else self.q
        self.v = np.zeros(3)
        self.w = np.zeros(3)
        self.i = y[_I] if np.all(np.isfinite(y[_I])) else self.i

    def _inside(self, r: FloatArray) -> bool:
        x, y, z = (float(c) for c in r)
        return 0.0 < x < self.x_hi and math.hypot(y, z) <= self.lateral_stop

    def _rates(
        self, y: FloatArray, u: FloatArray | None, f_ext: FloatArray, tau_ext: FloatArray
    ) -> FloatArray:
        """d/dt of the state vector (docs Eqs. 14-19); `u` None: currents held."""
        r, v, q, w, i = y[_R], y[_V], y[_Q], y[_W], y[_I]
        q = q / np.linalg.norm(q)
        rot = rotation_matrix(q)
        k = self.model.matrix(r, rot[:, 0])
        wrench = k @ i
        acc = (wrench[:3] + f_ext) / self.m + self.gvec
        tau_b = rot.T @ (wrench[3:] + tau_ext)
        tau_b[0] -= self.c_roll * w[0]
        jw = self.J * w
        gyro = np.array(
            [w[1] * jw[2] - w[2] * jw[1], w[2] * jw[0] - w[0] * jw[2], w[0] * jw[1] - w[1] * jw[0]]
        )
        w_dot = (tau_b - gyro) / self.J
        qw, qx, qy, qz = q
        wx, wy, wz = w
        q_dot = 0.5 * np.array(
            [
                -qx * wx - qy * wy - qz * wz,
                qw * wx + qy * wz - qz * wy,
                qw * wy - qx * wz + qz * wx,
                qw * wz + qx * wy - qy * wx,
            ]
        )
        if u is None:
            i_dot = np.zeros_like(i)
        else:
            c = self.coils
            i_dot = (u - c.resistance * i) / c.inductance
            # The chopper's current limit: dI/dt cannot push |I| past it.
            i_dot[((i >= c.i_max) & (i_dot > 0.0)) | ((i <= -c.i_max) & (i_dot < 0.0))] = 0.0
        return np.concatenate([v, acc, q_dot, w_dot, i_dot])

    def _current_only(self, u: FloatArray) -> FloatArray:
        """Exact RL response of every coil over one period (the rod rests on a stop)."""
        c = self.coils
        i_inf = u / c.resistance
        i = i_inf + (self.i - i_inf) * np.exp(-c.resistance * self.dt / c.inductance)
        out: FloatArray = np.clip(i, -c.i_max, c.i_max)
        return out
