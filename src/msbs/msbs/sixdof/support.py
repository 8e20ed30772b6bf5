"""The support the rod rests on before lift-off, and the lift-off reference (issue 24 item 6;
docs/model-6dof.md, Section 18). The seed's Figure 10: the rod is lifted from its support
and suspended in six degrees of freedom, then the 0.098 N x step comes on.

**The support** (`Support`, SUPPORT_PARAMS): two plates across the rod under its ends, at
x = x_h +- support_spacing / 2 about the hover pose's x (the coil stations' midpoint), each
with a V notch of half-angle support_notch from the horizontal; the rod's centre rests at
support_z touching all four flanks with zero force. Each flank is a line in the y-z plane
through its notch's bottom, touching the rod's round surface at one point: with e the
rod's axis and d the flank's direction, n = e x d / |e x d| (turned into the notch), the
axis stands h = (r - E) . n from the flank (E its notch bottom), the penetration is
delta = a1 - h, and the contact point is the flank's point nearest the axis (inside the
rod's length l1, else no contact). Per flank, the penalty law

    N = max(0, k delta + c d(delta)/dt)    (delta > 0; the damper may not pull)
    F_t = -v_t min(c_t, mu N / |v_t|)      (Coulomb with a viscous core below mu N / c_t)

acts at the contact point (v_t the rod's tangential material velocity there, including
its rotation): the support pushes, never pulls. Why notches: on flat edges a round rod
rolls sideways under any y force (rolling needs no slip, friction cannot hold it); the
notch centres y and yaw, friction holds x and roll.

**Values** (per flank): k = 2e4 N/m and c = 40 N s/m, mu = 0.3, c_t = 20 N s/m. The weight
(0.70-0.77 N) sags the rod 11-12 um (0.2 % of the 5 mm lift); the contact modes lie near
120-170 Hz, damped at about 0.9-1, twenty times above the 6 Hz of the z loop, so the loop
sees a rigid support. A steel contact (1e7 N/m) would need microsecond steps for no gain
in what the loop sees. The loop's plant integrates the contact in `support_substeps` inner
steps of the 0.5 ms period (10: 50 us) by semi-implicit Euler: omega h ~ 0.05 rad and
c h / m ~ 0.1, far inside its stability bound (omega h < 2); `Support` refuses, naming
them, values whose inner step would not resolve the contact (omega h > 0.5, or a damping
or friction rate c h / M > 0.5, over the four flanks).

**The lift-off reference** (`LiftReference`, LIFT_PARAMS): with lift_time > 0 the
controller's targets of y, z, pitch and yaw start at the rod's rest pose (the mean of the
measured poses before lift_start, so the loops see no error on the support) and move to
their targets along the minimum-jerk ramp s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 over
lift_time from lift_start, with the ramp's acceleration times the mass (or J_t) and its
velocity times k_d fed forward. The four integrators start at the ramp's start (zero
before: no windup on the support). The x axis keeps the one-axis DFCF and its target: the
support holds the rod under the x target, so x has nothing to lift.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np
from numpy.typing import NDArray

from msbs.params import ParamError, ParamTable, Settings, number, spec

if TYPE_CHECKING:  # the controller imports nothing from here at run time
    from msbs.sixdof.controller import SixDofController

__all__ = [
    "LIFT_PARAMS",
    "SUPPORT_KINDS",
    "SUPPORT_PARAMS",
    "LiftReference",
    "LiftSettings",
    "Support",
    "SupportSettings",
    "liftoff_metrics",
    "min_jerk",
]

FloatArray = NDArray[np.float64]

SUPPORT_KINDS = ("none", "edges")
# The resolution bounds of the inner step (module docstring): omega h and c h / M.
_OMEGA_H_MAX = 0.5
_RATE_H_MAX = 0.5
# Support.reachable's bound keeps this much [m] to spare for the flanks' rounding.
_BOUND_SPARE = 1e-6

SUPPORT_PARAMS = ParamTable(
    (
        spec(
            "support",
            "",
            "none",
            None,
            None,
            "the support under the rod: none, or two V-notched edges across it at its ends",
            SUPPORT_KINDS,
        ),
        spec(
            "support_z",
            "m",
            -0.005,
            -0.015,
            0.0,
            "z of the rod's centre resting in the notches with zero force",
        ),
        spec(
            "support_spacing",
            "m",
            0.08,
            0.005,
            1.0,
            "distance between the two edges along x, centred on the hover pose's x",
        ),
        spec(
            "support_notch",
            "rad",
            0.5,
            0.0,
            1.2,
            "half-angle of each edge's V notch from the horizontal (0: a flat edge)",
        ),
        spec("support_stiffness", "N/m", 2e4, 10.0, 1e8, "normal stiffness of each flank"),
        spec("support_damping", "N s/m", 40.0, 0.0, 1e5, "normal damping of each flank"),
        spec("support_friction", "", 0.3, 0.0, 2.0, "Coulomb friction coefficient mu"),
        spec(
            "support_friction_damping",
            "N s/m",
            20.0,
            1e-3,
            1e5,
            "viscous core of the friction below mu N / c_t (per flank)",
        ),
        spec(
            "support_substeps",
            "",
            10,
            1,
            1000,
            "inner steps per control period while the rod touches or may reach the support",
        ),
    )
)

LIFT_PARAMS = ParamTable(
    (
        spec(
            "lift_time",
            "s",
            0.0,
            0.0,
            100.0,
            "lift-off: minimum-jerk ramp time from the rest pose to the targets (0: none)",
        ),
        spec("lift_start", "s", 0.5, 0.0, 1e6, "lift-off: time the ramp starts"),
    )
)


@dataclass(frozen=True, slots=True)
class SupportSettings(Settings):
    """The support's geometry and contact law (SUPPORT_PARAMS)."""

    TABLE: ClassVar[ParamTable] = SUPPORT_PARAMS
    support: str
    support_z: float
    support_spacing: float
    support_notch: float
    support_stiffness: float
    support_damping: float
    support_friction: float
    support_friction_damping: float
    support_substeps: int


@dataclass(frozen=True, slots=True)
class LiftSettings(Settings):
    """The lift-off reference's timing (LIFT_PARAMS)."""

    TABLE: ClassVar[ParamTable] = LIFT_PARAMS
    lift_time: float
    lift_start: float


def min_jerk(tau: float) -> tuple[float, float, float]:
    """(s, ds/dtau, d2s/dtau2) of the minimum-jerk ramp at `tau` (0 before, 1 after)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (
        t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * tau + t2),
        60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2),
    )


class Support:
    """The two edges under the rod (module docstring) for a rod of radius `a1`, length
    `l1`, mass `mass` and transverse inertia `j_t`, hover x `x_hover`, control period
    `dt`. ``wrench(r, v, e, omega)`` gives the contact force and torque (world frame, about
    the centre) and both normal forces; ``impulses(...)`` integrates them over one period
    for the loop's plant. Refuses (ParamError, by name) values the inner step cannot
    resolve."""

    __slots__ = (
        "a1",
        "beta",
        "c",
        "cb",
        "ct",
        "edges",
        "h",
        "half",
        "k",
        "lines",
        "m",
        "mu",
        "n",
        "sb",
        "ze",
    )

    def __init__(
        self,
        settings: SupportSettings,
        a1: float,
        l1: float,
        mass: float,
        j_t: float,
        x_hover: float,
        dt: float,
    ) -> None:
        s = settings
        if s.support not in SUPPORT_KINDS[1:]:
            raise ParamError(f"support={s.support!r}: no support to build (allowed edges)")
        self.a1, self.half, self.m = a1, 0.5 * l1, mass
        self.k, self.c = s.support_stiffness, s.support_damping
        self.mu, self.ct = s.support_friction, s.support_friction_damping
        self.n = s.support_substeps
        self.h = dt / s.support_substeps
        self.beta = s.support_notch
        self.cb, self.sb = math.cos(self.beta), math.sin(self.beta)  # reachable()'s bound
        # The notches' bottom: the rod's centre rests at support_z touching both flanks.
        self.ze = s.support_z - a1 / math.cos(self.beta)
        half = 0.5 * s.support_spacing
        if half >= 0.5 * l1:
            raise ParamError(
                f"support_spacing={s.support_spacing:g} m: the edges must lie under the rod "
                f"(less than its length {l1:g} m)"
            )
        self.edges = (x_hover - half, x_hover + half)
        self.lines = self._lines()
        self._check(mass, j_t, half)

    def _check(self, mass: float, j_t: float, half: float) -> None:
        """ParamError naming a value whose contact the inner step h does not resolve."""
        h, k2, c2 = self.h, 4.0 * self.k, 4.0 * self.c  # four flanks
        j_rot = j_t / (half * half)  # the pitch mode's inertia at the edges' lever
        omega_h = h * math.sqrt(k2 / min(mass, j_rot))
        if omega_h > _OMEGA_H_MAX:
            raise ParamError(
                f"support_stiffness={self.k:g} N/m with support_substeps={self.n}: the contact "
                f"mode turns {omega_h:.3g} rad per inner step (at most {_OMEGA_H_MAX}): lower "
                "the stiffness or raise support_substeps"
            )
        for name, value in (("support_damping", c2), ("support_friction_damping", 4 * self.ct)):
            rate = value * h / min(mass, j_rot)
            if rate > _RATE_H_MAX:
                raise ParamError(
                    f"{name}={value / 4:g} N s/m with support_substeps={self.n}: c h / M = "
                    f"{rate:.3g} per inner step (at most {_RATE_H_MAX}): lower it or raise "
                    "support_substeps"
                )

    def _lines(self) -> list[tuple[float, float, float, float, float]]:
        """Each flank as (x_k, d_y, d_z, in_y, in_z): the line through the notch bottom
        (x_k, 0, z_b) along (0, d_y, d_z), and its inward normal in the y-z plane."""
        cb, sb = math.cos(self.beta), math.sin(self.beta)
        return [(xe, cb, sg * sb, -sg * sb, cb) for xe in self.edges for sg in (1.0, -1.0)]

    def _geometry(
        self, line: tuple[float, float, float, float, float], r: Sequence[float], e: Sequence[float]
    ) -> tuple[float, float, float, float, float, float] | None:
        """(delta, n_x, n_y, n_z, rho_y', s) of one flank: the penetration, the contact
        normal (pushing the rod), and the contact point's arm t (on the flank) with the
        axis station s; None when the flank lies beyond the rod's end."""
        xe, dy, dz, iy, iz = line
        wx, wy, wz = r[0] - xe, r[1], r[2] - self.ze
        c = e[1] * dy + e[2] * dz
        wd = wy * dy + wz * dz
        s = (c * wd - (wx * e[0] + wy * e[1] + wz * e[2])) / (1.0 - c * c)
        if abs(s) > self.half:
            return None
        # n = e x d, turned to point into the notch (towards the resting rod's axis).
        nx, ny, nz = e[1] * dz - e[2] * dy, -e[0] * dz, e[0] * dy
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if ny * iy + nz * iz < 0.0:
            nn = -nn
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        return self.a1 - (wx * nx + wy * ny + wz * nz), nx, ny, nz, wd + s * c, s

    def penetrations(self, r: Sequence[float], e: Sequence[float]) -> tuple[float, ...]:
        """Each flank's penetration delta [m] (negative: a gap) for the rod at `r`, axis `e`
        (-inf where the flank lies beyond the rod's end); two flanks per edge."""
        out = []
        for line in self.lines:
            g = self._geometry(line, r, e)
            out.append(-math.inf if g is None else g[0])
        return tuple(out)

    def wrench(
        self, r: Sequence[float], v: Sequence[float], e: Sequence[float], om: Sequence[float]
    ) -> tuple[list[float], list[float], tuple[float, ...]]:
        """(F [N], tau [N m] about the centre, each flank's normal force [N]) of the support
        on the rod at `r` with velocity `v`, axis `e` and world angular velocity `om`."""
        f = [0.0, 0.0, 0.0]
        tq = [0.0, 0.0, 0.0]
        normals = [0.0] * len(self.lines)
        for j, line in enumerate(self.lines):
            g = self._geometry(line, r, e)
            if g is None or g[0] <= 0.0:
                continue
            delta, nx, ny, nz, t, _ = g
            # The contact point (on the flank) relative to the centre.
            px, py, pz = line[0] - r[0], t * line[1] - r[1], self.ze + t * line[2] - r[2]
            vx = v[0] + om[1] * pz - om[2] * py
            vy = v[1] + om[2] * px - om[0] * pz
            vz = v[2] + om[0] * py - om[1] * px
            vn = vx * nx + vy * ny + vz * nz
            big_n = self.k * delta - self.c * vn
            if big_n <= 0.0:
                continue  # the damper may not pull: the rod leaves the flank
            tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
            vt = math.sqrt(tx * tx + ty * ty + tz * tz)
            gf = 0.0 if vt == 0.0 else min(self.ct, self.mu * big_n / vt)
            fx, fy, fz = big_n * nx - gf * tx, big_n * ny - gf * ty, big_n * nz - gf * tz
            f[0] += fx
            f[1] += fy
            f[2] += fz
            tq[0] += py * fz - pz * fy
            tq[1] += pz * fx - px * fz
            tq[2] += px * fy - py * fx
            normals[j] = big_n
        return f, tq, tuple(normals)

    def reachable(
        self, r: Sequence[float], v: Sequence[float], e: Sequence[float], reach: float
    ) -> bool:
        """Whether an edge lies within `reach` [m] plus the rod's motion of one period's
        worth `reach` of the rod's underside: False means the period needs no contact.

        First a bound that needs no flank's geometry (~30 bytecodes where the four flanks
        take ~700, every period of a lift-off run after the lift): every point of the
        rod's axis lies in the box |y| <= |r_y| + half |e_y|, z >= r_z - half |e_z|, so its
        distance from each flank's line is at least that box's distance from the flank's
        trace in the y-z plane, B (the common normal's y-z part is along the flank's
        inward normal; cos and sin of the notch, in [0, 1.2] rad, are >= 0). B above
        a1 + reach, with 1 um to spare for rounding, leaves every penetration below
        -reach: the same False the flanks would give."""
        half, cb, sb = self.half, self.cb, self.sb
        low = r[2] - self.ze - half * abs(e[2])
        if low * cb - (abs(r[1]) + half * abs(e[1])) * sb >= self.a1 + reach + _BOUND_SPARE:
            return False
        return max(self.penetrations(r, e)) > -reach

    def impulses(
        self,
        state: tuple[list[float], list[float], list[float], list[float]],
        acc: Sequence[float],
        torque: Sequence[float],
        inertia: tuple[float, float],
        dt: float,
    ) -> tuple[list[float], list[float], list[float], list[float]] | None:
        """The support's share of one period for the loop's plant, or None when it cannot
        touch the rod in it. `state` = (r, v, e, L) at the period's start (world frame; L
        the angular momentum), `acc` the rest of the acceleration [m/s^2] and `torque` the
        rest of the torque [N m] (each the period's mean), `inertia` (J_xx, J_t).

        Integrates the rod in `support_substeps` inner steps (semi-implicit Euler) with
        the contact wrench of each step; returns the contact's force impulse int F dt, its
        double integral int (T - t) F dt, the torque impulse int tau dt and that over the
        period's first half int_0^{T/2} tau dt, which the plant adds to its exact update."""
        r, v, e, ang = state
        # The squared norms written out: sum() of a generator's squares adds the same
        # doubles in the same order, with a generator per norm (three a period).
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        lt = math.sqrt(ang[0] * ang[0] + ang[1] * ang[1] + ang[2] * ang[2]) / inertia[1]
        a = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
        reach = (speed + lt * self.half) * dt + 0.5 * a * dt * dt + 1e-6
        if not self.reachable(r, v, e, reach):
            return None
        r, v, e, ang = list(r), list(v), list(e), list(ang)  # stepped below: copies
        jx, jt = inertia
        dj = 1.0 / jx - 1.0 / jt
        h, m = self.h, self.m
        jf, df, jq, jq2 = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        for j in range(self.n):
            sp = dj * (ang[0] * e[0] + ang[1] * e[1] + ang[2] * e[2])
            om = [ang[i] / jt + sp * e[i] for i in range(3)]
            f, tq, _ = self.wrench(r, v, e, om)
            first = min(max(0.5 * dt - j * h, 0.0), h)  # this step's part in the first half
            lever = dt - (j + 0.5) * h
            for i in range(3):
                jf[i] += f[i] * h
                df[i] += f[i] * h * lever
                jq[i] += tq[i] * h
                jq2[i] += tq[i] * first
                v[i] += h * (f[i] / m + acc[i])
                r[i] += h * v[i]
                ang[i] += h * (tq[i] + torque[i])
            e = _turned(e, om, h)
        return jf, df, jq, jq2


def _turned(e: Sequence[float], om: Sequence[float], h: float) -> list[float]:
    """The unit axis `e` turned by the angular velocity `om` over `h` (first order,
    renormalised)."""
    x = e[0] + h * (om[1] * e[2] - om[2] * e[1])
    y = e[1] + h * (om[2] * e[0] - om[0] * e[2])
    z = e[2] + h * (om[0] * e[1] - om[1] * e[0])
    n = 1.0 / math.sqrt(x * x + y * y + z * z)
    return [x * n, y * n, z * n]


class LiftReference:
    """The controller's lift-off set-points (module docstring) for `controller`'s four
    AxisLoops (y, z, pitch, yaw): ``step(pose, valid)`` once per sample (the first call is
    sample 0) sets their targets and returns the four feed-forward terms [N, N m]."""

    __slots__ = ("dt", "ff", "final", "k", "k_d", "loops", "masses", "n_rest", "rest", "settings")

    def __init__(self, settings: LiftSettings, controller: SixDofController) -> None:
        if settings.lift_time <= 0.0:
            raise ParamError("lift_time=0: no lift-off reference to build (give lift_time > 0)")
        self.settings = settings
        self.loops = controller.loops
        self.final = [lp.target for lp in controller.loops]
        s = controller.settings
        m = s.model.model.mass
        j_t = m * (3.0 * s.model.model.rod_radius**2 + s.model.model.rod_length**2) / 12.0
        self.masses = (m, m, j_t, j_t)
        self.k_d = [lp.k_d for lp in controller.loops]
        self.dt = s.x.control_period
        self.k = 0
        self.rest = [0.0] * 4
        self.n_rest = 0
        self.ff = [0.0] * 4

    def step(self, pose: Sequence[float], valid: Sequence[bool]) -> list[float]:
        """Sample k's targets and feed-forward (y, z, pitch, yaw); before the ramp the
        targets follow the mean measured rest pose and the integrators stay at zero."""
        t = self.k * self.dt
        self.k += 1
        s = self.settings
        if t < s.lift_start:
            if all(valid):
                self.n_rest += 1
                w = 1.0 / self.n_rest
                rest = zip(self.rest, pose[1:], strict=True)
                self.rest = [a + w * (float(p) - a) for a, p in rest]
            for lp, target in zip(self.loops, self.rest, strict=True):
                lp.target = target if self.n_rest else lp.target
                lp.integral = 0.0
            return [0.0] * 4
        tau = (t - s.lift_start) / s.lift_time
        pos, vel, acc = min_jerk(tau)
        out = self.ff
        for j, lp in enumerate(self.loops):
            span = self.final[j] - self.rest[j] if self.n_rest else 0.0
            lp.target = self.final[j] - span * (1.0 - pos)
            v = span * vel / s.lift_time
            out[j] = self.masses[j] * span * acc / (s.lift_time * s.lift_time) + self.k_d[j] * v
        return out


def lift_targets(
    t: FloatArray,
    rest: Sequence[float] | FloatArray,
    final: Sequence[float] | FloatArray,
    settings: LiftSettings,
) -> FloatArray:
    """The lift reference's targets (n, len(rest)) at the times `t` [s], from `rest` to
    `final` (the rest pose before lift_start)."""
    tau = (np.asarray(t, dtype=np.float64) - settings.lift_start) / settings.lift_time
    c = np.clip(tau, 0.0, 1.0)
    s = c**3 * (10.0 - 15.0 * c + 6.0 * c * c)
    r = np.asarray(rest, dtype=np.float64)
    f = np.asarray(final, dtype=np.float64)
    out: FloatArray = r[None, :] + (f - r)[None, :] * s[:, None]
    return out


def liftoff_metrics(
    values: Mapping[str, object],
    support: Support,
    t: FloatArray,
    pose: FloatArray,
    voltages: FloatArray,
) -> dict[str, object]:
    """The lift-off run's figures (docs Section 18) from its series: the lift-off time
    (contact lost for good), the time in contact and the number of touch-downs, the rise
    time of z to within 5 % of its lift and stay there until the x step, the overshoot,
    every axis's largest deviation from the lift reference during the lift and from its
    target after the x step, and each coil's voltage peak against u_max. Contact is read
    from the true pose (a penetration at either edge)."""
    lift = LiftSettings.from_values(values)
    targets = np.array([number(values[k], k) for k in _TARGETS])
    step_t = number(values["disturbance_start"], "disturbance_start")
    u_max = number(values["u_max"], "u_max")
    before = t < lift.lift_start
    rest = pose[before].mean(axis=0) if before.any() else pose[0]
    touching = np.array([max(support.penetrations(p[:3], _axis(p[3], p[4]))) > 0.0 for p in pose])
    after = t >= lift.lift_start
    on = np.flatnonzero(touching)
    # Contact lost for good: the sample after the last that touched (None: still on it).
    liftoff = float(t[on[-1] + 1]) if on.size and on[-1] + 1 < t.size else None
    touches = int(np.count_nonzero(np.diff(touching.astype(np.int8)) == 1) + touching[0])
    ref = pose.copy()
    ref[:, 1:] = lift_targets(t, rest[1:], targets[1:], lift)
    ref[:, 0] = targets[0]
    lifting = after & (t < step_t)
    stepped = t >= step_t
    span = targets[2] - rest[2]
    zerr = np.abs(pose[:, 2] - targets[2])
    outside = np.flatnonzero(lifting & (zerr > 0.05 * abs(span)))
    rise = None
    if lifting.any() and (outside.size == 0 or outside[-1] + 1 < np.flatnonzero(lifting)[-1]):
        last = outside[-1] + 1 if outside.size else np.flatnonzero(lifting)[0]
        rise = float(t[last] - lift.lift_start)
    over = float(np.max((pose[lifting, 2] - targets[2]) * np.sign(span))) if lifting.any() else 0.0
    peaks = np.abs(voltages).max(axis=0) if voltages.size else np.zeros(voltages.shape[1])
    return {
        "lift_start_s": lift.lift_start,
        "lift_time_s": lift.lift_time,
        "rest_pose": [float(v) for v in rest],
        "lift_height_mm": float(span) * 1e3,
        "liftoff_s": liftoff,
        "contact_s": float(on.size * (t[1] - t[0])) if t.size > 1 else 0.0,
        "touchdowns": touches,
        "rise_time_5pct_s": rise,
        "overshoot_mm": max(over, 0.0) * 1e3,
        "overshoot_pct": max(over, 0.0) / abs(span) * 100.0 if span else 0.0,
        "lift_max_dev": _max_devs(pose, ref, lifting),
        "step_max_dev": _max_devs(pose, np.broadcast_to(targets, pose.shape), stepped),
        "voltage_peak_V": [float(v) for v in peaks],
        "voltage_peak_max_V": float(peaks.max()) if peaks.size else 0.0,
        "u_max_V": u_max,
        "voltage_peak_fraction": float(peaks.max()) / u_max if peaks.size else 0.0,
    }


_TARGETS = ("target", "target_y", "target_z", "target_pitch", "target_yaw")
_AXES = ("x", "y", "z", "pitch", "yaw")


def _max_devs(pose: FloatArray, ref: FloatArray, mask: NDArray[np.bool_]) -> dict[str, float]:
    """Per axis, the largest |pose - ref| over `mask` in mm (x, y, z) or mrad."""
    if not mask.any():
        return {}
    dev = np.abs(pose[mask] - ref[mask]).max(axis=0) * 1e3
    return {f"{a}_{'mm' if j < 3 else 'mrad'}": float(dev[j]) for j, a in enumerate(_AXES)}


def _axis(pitch: float, yaw: float) -> tuple[float, float, float]:
    """The rod's axis of (pitch, yaw) (msbs.sixdof.pose, docs Eq. 13)."""
    cp = math.cos(pitch)
    return math.cos(yaw) * cp, math.sin(yaw) * cp, -math.sin(pitch)
