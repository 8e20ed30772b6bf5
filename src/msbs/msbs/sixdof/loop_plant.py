"""The 6-DOF plant of the offline loop: one K per control period, everything else exact for it
(docs/model-6dof.md, Section 9).

`SixDofPlant` (stage 1) evaluates the exact K(pose) at every RK4 stage: 8 evaluations and
1.2-2.4 ms of CPU per 0.5 ms period. This plant takes the same state, inputs, stops and
limits, and advances one period with

- K held at the pose of the period's middle, predicted from the state at its start
  (r + v T/2, the axis turned by the angular velocity for T/2), read from a WrenchTable
  (msbs.sixdof.table, docs Eq. 21). The rod moves microns in a period: K changes by
  ~1e-6 of itself over it, and the midpoint makes the error second order, ~1e-10;
- each coil's RL response exact for its held voltage (docs Eq. 19):
  I(t) = I_inf + (I_0 - I_inf) exp(-t/tau), tau = L/R, I_inf = u/R, with the current limit
  exact too (the current rests at the limit from the time it reaches it);
- the translation exact for that K: v and r take the first and second time integrals of
  (K_F I(t) + F_ext)/m + g, which are linear in the per-coil integrals of I(t);
- the rotation by the angular impulse in the world frame, where no gyroscopic term
  appears (dL/dt = tau): a kick of half the impulse, a drift of the attitude by the
  angular velocity of the momentum at mid-period (for the axisymmetric rod
  omega = L/J_t + (1/J_xx - 1/J_t)(e . L) e), a kick of the other half; then the roll
  rate's passive damping exp(-c_roll T / J_xx). With no torque the world angular
  momentum is conserved exactly.

Cost: one table lookup, one product of a 118 x 20 matrix per node (the coils' map from the
voltages and start currents to the integrals, composed with the node's K and its
derivatives) with (u, I_0), and ~200 float operations on the rigid body (kept as Python
floats: numpy's set-up costs more than the arithmetic on three values): ~20 us of CPU per
period, against 1.2-2.4 ms. tests/msbs_controller/test_sixdof_loop.py compares it with
SixDofPlant over the same voltages.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.rigid_body import SixDofPlant, inertia
from msbs.sixdof.support import Support
from msbs.sixdof.table import Node, WrenchTable, WrenchTableSettings, hover_pose

__all__ = ["LoopPlant"]

FloatArray = NDArray[np.float64]
_ZERO3 = (0.0, 0.0, 0.0)  # no external force or torque


class LoopPlant(SixDofPlant):
    """The simulated rod in 6 DOF for the offline loop: K once per period from `table`
    (built from `settings` and `table_settings` when not given), the rest exact for it.

    The interface is SixDofPlant's: ``step(u, f_ext, tau_ext)`` with the coil voltages
    held, ``reset``, the state r, v, q, w, i (arrays; held as floats inside) and
    ``in_gap``; ``currents`` is i as a list of floats (a new one every step), ``pose`` (x,
    y, z, pitch, yaw), ``roll`` and ``roll_rate`` the free roll. ``step_currents`` (an
    ideal current drive) is not offered."""

    __slots__ = (
        "_a1",
        "_a3",
        "_c3",
        "_coil",
        "_d",
        "_d_buf",
        "_dj",
        "_e",
        "_ed",
        "_gz",
        "_gz_dt",
        "_gz_hd2",
        "_h",
        "_h_i1",
        "_h_kw",
        "_half_dt",
        "_hd2",
        "_i1",
        "_im",
        "_imin",
        "_inv_r",
        "_jt",
        "_jx",
        "_kw",
        "_l",
        "_n",
        "_pack_d",
        "_pack_ui",
        "_pose",
        "_q",
        "_q_cache",
        "_q_mat",
        "_q_node",
        "_r",
        "_roll_decay",
        "_roll_loss",
        "_u",
        "_ui",
        "_ui_buf",
        "_umax",
        "_v",
        "currents",
        "support",
        "table",
    )

    def __init__(
        self,
        settings: SixDofSettings,
        table: WrenchTable | None = None,
        table_settings: WrenchTableSettings | None = None,
    ) -> None:
        self._r = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._q = [1.0, 0.0, 0.0, 0.0]
        # The rod's axis of q, kept with it: the period's update computes it for the roll
        # damping at its end, and reads it at the next start, the pose and the moments.
        self._e = _axis(*self._q)
        # The pose of (r, q), computed once per state: the loop reads it twice a period
        # (its record and C1); every assignment of r or q forgets it.
        self._pose: tuple[float, float, float, float, float] | None = None
        self._l = [0.0, 0.0, 0.0]
        self.currents = [0.0] * 10
        self._u = [0.0] * 10
        j = inertia(settings.model)
        self._jx = float(j[0])
        self._jt = float(j[1])
        super().__init__(settings)
        if table is None:
            table = WrenchTable(
                self.model, hover_pose(settings), table_settings or WrenchTableSettings.from_table()
            )
        self.table = table
        dt = self.dt
        tau = self.coils.inductance / self.coils.resistance
        om = -np.expm1(-dt / tau)  # 1 - exp(-T/tau), to full precision
        self._ed = 1.0 - om
        # Integrals of exp(-t/tau) over the period: int_0^T, int_0^T (T - t) (the double
        # integral), int_0^{T/2}; a held current's are T, T^2/2, T/2 (docs Eq. 22).
        c3 = np.stack([tau * om, tau * dt - tau * tau * om, -tau * np.expm1(-0.5 * dt / tau)], 1)
        t3 = np.array([dt, 0.5 * dt * dt, 0.5 * dt])
        # With I_inf = u / R: I(T) = u a1 + I_0 exp(-T/tau), and the three integrals
        # u (t3 - c3) / R + I_0 c3 (one product each per coil).
        self._c3 = c3
        self._a3 = (t3[None, :] - c3) / self.coils.resistance[:, None]
        self._a1 = om / self.coils.resistance
        self._half_dt = 0.5 * dt
        self._hd2 = 0.5 * dt * dt
        self._im = 1.0 / self.m
        self._inv_r = 1.0 / self.coils.resistance
        self._gz = float(self.gvec[2])
        # Per-run products of the period's update, made once (the same doubles every step).
        self._gz_dt = self._gz * dt
        self._gz_hd2 = self._gz * self._hd2
        self._roll_decay = math.exp(-self.c_roll * dt / self._jx)
        self._roll_loss = 1.0 - self._roll_decay
        self._dj = 1.0 / self._jx - 1.0 / self._jt
        if not np.all(self.coils.u_max == self.coils.u_max[0]):
            raise ValueError("LoopPlant: every coil's chopper must share one u_max")
        self._umax = float(self.coils.u_max[0])
        self._imin = float(self.coils.i_max.min())
        # One matrix maps (u, I_0) (20) to I(T) (10) and the three integrals per coil (30):
        # I(T)_k = a1_k u_k + ed_k I_0k, w_kc = a3_kc u_k + c3_kc I_0k (block diagonal).
        n = self._n = self.coils.count
        # (u, I_0) goes to numpy through struct, packed into one buffer that a view made
        # once reads (packing into it and no new array: 0.35 us less than np.frombuffer of a
        # packed bytes; half np.array of the list). Likewise (1, p - g) and its product.
        self._ui_buf = bytearray(16 * n)
        self._ui = np.frombuffer(self._ui_buf)
        self._pack_ui = struct.Struct(f"={2 * n}d").pack_into
        ui = np.zeros((n + 3 * n, 2 * n))
        for k in range(n):
            ui[k, k] = self._a1[k]
            ui[k, n + k] = self._ed[k]
            for c in range(3):
                ui[n + 3 * k + c, k] = self._a3[k, c]
                ui[n + 3 * k + c, n + k] = c3[k, c]
        self._coil = ui
        # The product of `_wrench_impulses` goes into one buffer, read through two views
        # made once (a new array and two slices a period cost ~1 us): the 6 x 18 rows
        # composed with the pose offset, and I(T).
        self._h = np.zeros(6 * 18 + n)
        self._h_kw = self._h[: 6 * 18].reshape(6, 18)
        self._h_i1 = self._h[6 * 18 :]
        self._d_buf = bytearray(6 * 8)
        self._d = np.frombuffer(self._d_buf)
        self._pack_d = struct.Struct("=6d").pack_into
        self._kw = np.zeros(6 * 3)
        self._q_cache: dict[tuple[int, int, int, int, int], FloatArray] = {}
        self._q_node: Node | None = None
        self._q_mat = np.zeros((0, 0))
        self._i1: list[float] = []
        # The support under the rod (msbs.sixdof.support), None: none (every scenario but
        # the lift-off); set it before stepping.
        self.support: Support | None = None

    # The state as arrays, SixDofPlant's interface; held as floats.
    @property  # SixDofPlant's slot, a property here
    def r(self) -> FloatArray:
        """Centre of mass [m], world frame."""
        return np.array(self._r)

    @r.setter
    def r(self, value: FloatArray) -> None:
        self._r = [float(c) for c in value]
        self._pose = None

    @property
    def v(self) -> FloatArray:
        """Velocity [m/s], world frame."""
        return np.array(self._v)

    @v.setter
    def v(self, value: FloatArray) -> None:
        self._v = [float(c) for c in value]

    @property
    def q(self) -> FloatArray:
        """Attitude quaternion (w, x, y, z), body to world."""
        return np.array(self._q)

    @q.setter
    def q(self, value: FloatArray) -> None:
        self._q = [float(c) for c in value]
        self._e = _axis(*self._q)
        self._pose = None

    @property
    def w(self) -> FloatArray:
        """Body angular velocity [rad/s]: J^-1 R^T L of the world angular momentum L that
        the plant carries (set q before w)."""
        rot = _matrix(*self._q)
        lx, ly, lz = self._l
        return np.array(
            [
                (rot[0] * lx + rot[3] * ly + rot[6] * lz) / self._jx,
                (rot[1] * lx + rot[4] * ly + rot[7] * lz) / self._jt,
                (rot[2] * lx + rot[5] * ly + rot[8] * lz) / self._jt,
            ]
        )

    @w.setter
    def w(self, value: FloatArray) -> None:
        bx, by, bz = (
            float(value[0]) * self._jx,
            float(value[1]) * self._jt,
            float(value[2]) * self._jt,
        )
        rot = _matrix(*self._q)
        self._l = [
            rot[0] * bx + rot[1] * by + rot[2] * bz,
            rot[3] * bx + rot[4] * by + rot[5] * bz,
            rot[6] * bx + rot[7] * by + rot[8] * bz,
        ]

    @property
    def i(self) -> FloatArray:
        """Coil currents [A] (10)."""
        return np.array(self.currents)

    @i.setter
    def i(self, value: FloatArray) -> None:
        self.currents = [float(c) for c in value]

    @property
    def u(self) -> FloatArray:
        """The coil voltages [V] (10) applied over the last period."""
        return np.array(self._u)

    @u.setter
    def u(self, value: FloatArray) -> None:
        self._u = [float(c) for c in value]

    @property
    def axis(self) -> tuple[float, float, float]:
        """The rod's axis e as floats."""
        return self._e

    @property
    def e(self) -> FloatArray:
        """The rod's axis (tail to head), world frame."""
        return np.array(self._e)

    @property
    def pose(self) -> tuple[float, float, float, float, float]:
        """(x, y, z, pitch, yaw) [m, rad] of the rod now."""
        pose = self._pose
        if pose is None:
            ex, ey, ez = self._e
            x, y, z = self._r
            pose = self._pose = (x, y, z, math.atan2(-ez, math.hypot(ex, ey)), math.atan2(ey, ex))
        return pose

    @property
    def roll(self) -> float:
        """The roll angle [rad] of the z-y-x angles (free: nothing holds it)."""
        w, x, y, z = self._q
        return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))

    @property
    def attitude(self) -> tuple[list[float], list[float]]:
        """(q, L): the quaternion and the world angular momentum [N m s] as floats (new lists
        every step: a loop may keep them; `roll_of` turns a run of them into roll)."""
        return self._q, self._l

    def roll_of(self, q: FloatArray, ang: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(roll [rad], roll rate [rad/s]) of a run of attitudes: quaternions `q` (n, 4) and
        world angular momenta `ang` (n, 3), with this rod's inertia."""
        if q.size == 0:
            return np.zeros(0), np.zeros(0)
        w, x, y, z = q.T
        roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        e = np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)], 1)
        rate: FloatArray = np.einsum("ij,ij->i", e, ang) / self._jx
        return roll, rate

    @property
    def roll_rate(self) -> float:
        """The roll rate [rad/s] (body x): e . L / J_xx."""
        ex, ey, ez = self._e
        lx, ly, lz = self._l
        return (ex * lx + ey * ly + ez * lz) / self._jx

    def step(
        self,
        u: FloatArray | Sequence[float],
        f_ext: FloatArray | Sequence[float] | None = None,
        tau_ext: FloatArray | Sequence[float] | None = None,
    ) -> None:
        """Advance one control period with the coil voltages `u` [V] (10) held (each
        clamped to its chopper's u_max), an external force `f_ext` [N] and torque `tau_ext`
        [N m] (world frame, about the centre of mass; default none)."""
        n = self._n
        vals = u.tolist() if isinstance(u, np.ndarray) else list(u)
        if len(vals) != n or not math.isfinite(sum(vals)):
            self._checked("coil voltages", np.asarray(u, dtype=np.float64), n)  # raises
        um = self._umax
        if max(vals) > um or min(vals) < -um:
            vals = [um if x > um else -um if x < -um else x for x in vals]
        self._u = vals
        self._advance(None, None, f_ext, tau_ext)

    def step_currents(
        self, i: FloatArray, f_ext: FloatArray | None = None, tau_ext: FloatArray | None = None
    ) -> None:
        """Not offered: the loop drives voltages (SixDofPlant.step_currents has it)."""
        raise NotImplementedError("LoopPlant takes coil voltages: use SixDofPlant.step_currents")

    def _advance(
        self,
        u: FloatArray | None,
        held: FloatArray | None,
        f_ext: FloatArray | Sequence[float] | None,
        tau_ext: FloatArray | Sequence[float] | None,
    ) -> None:
        # The voltages are self._u (step() sets them).
        self.k += 1
        if not self.in_gap:
            self.i = self._current_only(np.array(self._u))
            return
        dt = self.dt
        h = self._half_dt
        # (u, I_0) as 20 doubles through struct, into the buffer of the view `ui`.
        self._pack_ui(self._ui_buf, 0, *self._u, *self.currents)
        ui = self._ui
        # The pose at mid-period, predicted: K is read there (docs Section 9).
        qw, qx, qy, qz = self._q
        ex, ey, ez = self._e
        lx, ly, lz = self._l  # omega(L), inlined (every period)
        jt = self._jt
        sp = self._dj * (lx * ex + ly * ey + lz * ez)
        ox, oy, oz = lx / jt + sp * ex, ly / jt + sp * ey, lz / jt + sp * ez
        mx = ex + h * (oy * ez - oz * ey)
        my = ey + h * (oz * ex - ox * ez)
        mz = ez + h * (ox * ey - oy * ex)
        n = 1.0 / math.sqrt(mx * mx + my * my + mz * mz)
        mx, my, mz = mx * n, my * n, mz * n
        rx, ry, rz = self._r
        vx, vy, vz = self._v
        pose = (
            rx + h * vx,
            ry + h * vy,
            rz + h * vz,
            math.atan2(-mz, math.hypot(mx, my)),
            math.atan2(my, mx),
        )
        kf = self._wrench_impulses(pose, ui)  # (6 x 3, flat): K (int I, int (T-t) I, int^T/2 I)
        i1 = self._i1
        fx, fy, fz = _ZERO3 if f_ext is None else self._vector("external force", f_ext)
        tx, ty, tz = _ZERO3 if tau_ext is None else self._vector("external torque", tau_ext)
        im = self._im
        hd2 = self._hd2
        v1 = [
            vx + (kf[0] + fx * dt) * im,
            vy + (kf[3] + fy * dt) * im,
            vz + (kf[6] + fz * dt) * im + self._gz_dt,
        ]
        r1 = [
            rx + vx * dt + (kf[1] + fx * hd2) * im,
            ry + vy * dt + (kf[4] + fy * hd2) * im,
            rz + vz * dt + (kf[7] + fz * hd2) * im + self._gz_hd2,
        ]
        sup = (
            None if self.support is None else self._support_impulses(kf, (fx, fy, fz), (tx, ty, tz))
        )
        if sup is not None:  # the support's share, added to the exact update
            jf, df, _, _ = sup
            v1 = [v1[i] + jf[i] * im for i in range(3)]
            r1 = [r1[i] + df[i] * im for i in range(3)]
        # Rotation: kick (half the impulse), drift, kick (the rest).
        # World angular velocity of the mid-period momentum about the mid-period axis:
        # R J^-1 R^T L = L/J_t + (1/J_xx - 1/J_t)(e . L) e for the axisymmetric rod.
        hx, hy, hz = lx + kf[11] + tx * h, ly + kf[14] + ty * h, lz + kf[17] + tz * h
        if sup is not None:
            hx, hy, hz = hx + sup[3][0], hy + sup[3][1], hz + sup[3][2]
        sp = self._dj * (hx * mx + hy * my + hz * mz)
        px, py, pz = hx / jt + sp * mx, hy / jt + sp * my, hz / jt + sp * mz
        # _rotate(q, p dt) written out (a call and its tuple cost ~0.2 us a period).
        px, py, pz = px * dt, py * dt, pz * dt
        a2 = px * px + py * py + pz * pz
        if a2 < 1e-6:  # _rotate's series of cos(a/2) and sin(a/2)/a
            s = 0.5 - a2 * (1.0 / 48.0 - a2 / 3840.0)
            dw = 1.0 - a2 * (0.125 - a2 / 384.0)
            dx, dy, dz = s * px, s * py, s * pz
            w1 = dw * qw - dx * qx - dy * qy - dz * qz
            x1 = dw * qx + dx * qw + dy * qz - dz * qy
            y1 = dw * qy - dx * qz + dy * qw + dz * qx
            z1 = dw * qz + dx * qy - dy * qx + dz * qw
            n = 1.0 / math.sqrt(w1 * w1 + x1 * x1 + y1 * y1 + z1 * z1)
            w1, x1, y1, z1 = w1 * n, x1 * n, y1 * n, z1 * n
        else:
            w1, x1, y1, z1 = _rotate(qw, qx, qy, qz, px, py, pz)
        lx += kf[9] + tx * dt
        ly += kf[12] + ty * dt
        lz += kf[15] + tz * dt
        if sup is not None:
            lx, ly, lz = lx + sup[2][0], ly + sup[2][1], lz + sup[2][2]
        # Roll's passive damping: the spin part of L, (e . L) e, decays (docs Eq. 15).
        # _axis(q1), inlined.
        ex = 1.0 - 2.0 * (y1 * y1 + z1 * z1)
        ey = 2.0 * (x1 * y1 + w1 * z1)
        ez = 2.0 * (x1 * z1 - w1 * y1)
        spin = self._roll_loss * (ex * lx + ey * ly + ez * lz)
        self._l = [lx - spin * ex, ly - spin * ey, lz - spin * ez]
        self._q = [w1, x1, y1, z1]
        self._e = (ex, ey, ez)
        self._pose = None
        self.currents = i1
        if 0.0 < r1[0] < self.x_hi and math.hypot(r1[1], r1[2]) <= self.lateral_stop:
            self._r = r1
            self._v = v1
            return
        self._leave_gap(r1)

    def _leave_gap(self, r1: list[float]) -> None:
        """The rod left the gap at `r1`: it rests on the stop it reached, for good (as
        SixDofPlant)."""
        self.in_gap = False
        r1[0] = min(max(r1[0], 0.0), self.x_hi)
        lateral = math.hypot(r1[1], r1[2])
        if lateral > self.lateral_stop:
            r1[1] *= self.lateral_stop / lateral
            r1[2] *= self.lateral_stop / lateral
        self._r = r1
        self._v = [0.0, 0.0, 0.0]
        self._l = [0.0, 0.0, 0.0]

    def _wrench_impulses(self, pose: tuple[float, ...], ui: FloatArray) -> list[float]:
        """K(pose) times the three per-coil current integrals of the period (int I dt, int
        (T - t) I dt, int_0^{T/2} I dt), flat (6 x 3), for the held voltages and the
        currents at the period's start `ui` = (u, I_0) (20); sets self._i1 = I(T) (10).

        One product per period: per node the table's K(g), dK/dp (kst, 6 x 60) composed
        with the coils' map from (u, I_0) to the integrals (q_node: 6 x 18 x 20, and the 10
        rows of I(T)), so that the result is (1, p - g) . (q_node ui)."""
        node = self.table.node(pose)
        if node is not self._q_node:
            q = self._q_cache.get(node.key)
            if q is None:
                q = self._q_cache[node.key] = self._compose(node)
            self._q_node = node
            self._q_mat = q
        # The same product as .dot(), into the buffer (the method: np.dot's dispatch costs
        # 0.2 us more).
        self._q_mat.dot(ui, out=self._h)
        n = self._n
        i1: list[float] = self._h_i1.tolist()
        lim = self._imin
        if max(i1) > lim or min(i1) < -lim:  # a coil reaches its limit: the slow path
            out = self._coil.dot(ui)
            w = out[n:].reshape(n, 3)
            u = ui[:n]
            i1 = self._limited(w, ui[n:], u * self._inv_r, out[:n]).tolist()
            self._i1 = i1
            kw: list[float] = self.table.matrix(pose).dot(w).ravel().tolist()
            return kw
        self._i1 = i1
        g = node.pose
        x0, x1, x2, x3, x4 = pose
        self._pack_d(self._d_buf, 0, 1.0, x0 - g[0], x1 - g[1], x2 - g[2], x3 - g[3], x4 - g[4])
        out_kw: list[float] = self._d.dot(self._h_kw, out=self._kw).tolist()
        return out_kw

    def _support_impulses(
        self, kf: list[float], f: tuple[float, float, float], tq: tuple[float, float, float]
    ) -> tuple[list[float], list[float], list[float], list[float]] | None:
        """The support's impulses over this period (msbs.sixdof.support.Support.impulses)
        from the state at its start, with the coils' wrench and the loads as the period's
        mean besides the contact; None when the rod cannot touch the support in it."""
        support = self.support
        assert support is not None
        dt = self.dt
        im = self._im
        acc = [
            (kf[0] / dt + f[0]) * im,
            (kf[3] / dt + f[1]) * im,
            (kf[6] / dt + f[2]) * im + self._gz,
        ]
        torque = [kf[9] / dt + tq[0], kf[12] / dt + tq[1], kf[15] / dt + tq[2]]
        state = (self._r, self._v, list(self._e), self._l)
        return support.impulses(state, acc, torque, (self._jx, self._jt), dt)

    def _compose(self, node: Node) -> FloatArray:
        """The (6 x 18 + coils, 20) matrix of `_wrench_impulses` for `node`."""
        n = self._n
        mw = self._coil[n:].reshape(n, 3, 2 * n)  # (coils, 3 integrals, (u, I_0))
        kst = node.kst.reshape(6, 6, n)  # (1 + 5 derivatives, 6 rows, coils)
        q = np.einsum("mrk,kcj->mrcj", kst, mw).reshape(6 * 18, 2 * n)
        return np.vstack([q, self._coil[:n]])

    def _vector(self, what: str, value: object) -> list[float]:
        """Three finite floats of a force or torque (a sequence or an array), or ValueError."""
        if type(value) is list and len(value) == 3:  # the loop's loads: floats already
            a, b, c = value
            floats = type(a) is float and type(b) is float and type(c) is float
            if floats and math.isfinite(a + b + c):
                return value
        try:
            out = [float(c) for c in value] if isinstance(value, Iterable) else []
        except (TypeError, ValueError):
            out = []
        if len(out) != 3 or not math.isfinite(out[0] + out[1] + out[2]):
            self._checked(what, value, 3)  # raises, naming what was wrong
        return out

    def _limited(
        self, w: FloatArray, i0: FloatArray, i_inf: FloatArray, i1: FloatArray
    ) -> FloatArray:
        """The coils whose current reaches its limit within the period: the current rests
        at the limit from then on (the chopper's limit, docs Eq. 19). Rewrites their rows of
        `w`; returns the currents at the period's end."""
        c = self.coils
        dt = self.dt
        out = i1.copy()
        # Only coils beyond their own limit (the check before is against the smallest).
        for j in np.flatnonzero(np.abs(i1) > c.i_max):
            lim = math.copysign(float(c.i_max[j]), float(i1[j]))
            tau = float(c.inductance[j] / c.resistance[j])
            a0, ainf = float(i0[j]), float(i_inf[j])
            # Time the exponential reaches the limit (0 when it starts there).
            ratio = (ainf - a0) / (ainf - lim)
            ts = min(max(tau * math.log(ratio), 0.0), dt) if ratio > 1.0 else 0.0
            dd = a0 - ainf

            def part(a: float, horizon: float, _dd: float = dd, _tau: float = tau) -> float:
                # int_0^a (horizon - t) exp(-t/tau) dt
                ea = math.exp(-a / _tau)
                return horizon * _tau * (1.0 - ea) - _tau * _tau + _tau * (_tau + a) * ea

            ts2 = min(ts, 0.5 * dt)
            w[j, 0] = ainf * ts + dd * tau * (1.0 - math.exp(-ts / tau)) + lim * (dt - ts)
            w[j, 1] = (
                ainf * (dt * ts - 0.5 * ts * ts) + dd * part(ts, dt) + 0.5 * lim * (dt - ts) ** 2
            )
            w[j, 2] = ainf * ts2 + dd * tau * (1.0 - math.exp(-ts2 / tau)) + lim * (0.5 * dt - ts2)
            out[j] = lim
        return out


def _axis(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """The rod's axis e: the body x axis of unit quaternion (w, x, y, z)."""
    return 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)


def _matrix(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """The rotation matrix of unit quaternion (w, x, y, z), row by row (9 floats)."""
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )


def _rotate(
    qw: float, qx: float, qy: float, qz: float, px: float, py: float, pz: float
) -> tuple[float, float, float, float]:
    """Unit quaternion q turned by the world-frame rotation vector (px, py, pz) [rad]:
    exp(phi / 2) q, renormalised."""
    a2 = px * px + py * py + pz * pz
    if a2 < 1e-6:
        # Below 1 mrad per period (the loop's rod turns microradians): the series of
        # cos(a/2) and sin(a/2)/a to a^4, exact to 1e-20.
        s = 0.5 - a2 * (1.0 / 48.0 - a2 / 3840.0)
        dw = 1.0 - a2 * (0.125 - a2 / 384.0)
    else:
        angle = math.sqrt(a2)
        s = math.sin(0.5 * angle) / angle
        dw = math.cos(0.5 * angle)
    dx, dy, dz = s * px, s * py, s * pz
    w = dw * qw - dx * qx - dy * qy - dz * qz
    x = dw * qx + dx * qw + dy * qz - dz * qy
    y = dw * qy - dx * qz + dy * qw + dz * qx
    z = dw * qz + dx * qy - dy * qx + dz * qw
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n
