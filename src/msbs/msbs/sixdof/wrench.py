"""Force and torque of every coil on the rod at any pose: K(pose), the wrench per ampere
(docs/model-6dof.md, Sections 1, 4 and 6).

The rod is the x-axis model's magnetic-charge (pole) rod (paper Eq. 9): a pole of
strength +q_m at its head r_h = r + (l1/2) e and -q_m at its tail r_t = r - (l1/2) e, with

    q_m = M_x / l1,     M_x = 2 sqrt(a1^2 + l1^2) B1 pi a1^2        (paper Eq. 2; docs Eq. 1)

On the x axis this is exactly Eq. 9 (q_m N a2^2 / 2 is msbs.plant.force's C1). In the field
H (A/m) of the coils (msbs.sixdof.field) the rod feels, about its centre of mass,

    F   = q_m [H(r_h) - H(r_t)]                                    (docs Eq. 2)
    tau = (l1/2) q_m e x [H(r_h) + H(r_t)]                         (docs Eq. 3)

and both are linear in the coil currents: [F; tau] = K(r, e) I, K 6 x 10 (docs Eq. 9), one
column per coil at 1 A, in the world frame. They derive from the potential energy

    U = -q_m int_{-l1/2}^{l1/2} e . H(r + s e) ds                   (docs Eq. 4)

(F = -grad U, tau . u = -dU/d(angle about u); the tests check both by finite
differences). tau . e = 0 at every pose: no field can roll the rod (docs Section 4). The
rows the controller can use are F and the torques about the rod's pitch axis p and third
axis y' (msbs.sixdof.pose): the 5 x 10 ``reduced`` K5. Its condition number is taken
with the torques divided by the pole lever l1/2 (torque as an equivalent pole force, so
the rows share one unit, N/A): ``condition_number`` (docs Eq. 10).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from msbs.params import ParamError
from msbs.plant.force import PlantModel
from msbs.sixdof.coils import CoilSet, coil_set
from msbs.sixdof.field import coil_fields
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import angles_from_axis, axis_from_angles, rod_frame

__all__ = [
    "ENERGY_NODES",
    "LayoutReport",
    "WrenchModel",
    "check_layout",
    "layout_report",
    "pole_strength",
    "volume_poses",
]

FloatArray = NDArray[np.float64]

# Gauss-Legendre nodes of the energy's line integral (docs Eq. 4): the integrand is smooth
# on the rod (the nearest winding is >= 4 cm away against a 4.8 cm half-length), so 32
# nodes give it to round-off.
ENERGY_NODES = 32


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """a x b for a vector `a` (3,) and rows `b` (n, 3): np.cross's axis handling costs
    ~10x the product on arrays this small."""
    ax, ay, az = a
    bx, by, bz = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=1)


def pole_strength(model: PlantModel) -> float:
    """q_m = M_x / l1 [Wb] of the rod of `model` (paper Eq. 2; docs Eq. 1)."""
    l1 = model.rod_length
    a1 = model.rod_radius
    moment = 2.0 * math.sqrt(a1 * a1 + l1 * l1) * model.remanence * math.pi * a1 * a1
    return moment / l1


class WrenchModel:
    """K(pose) of a rod (`model`: its length, radius, remanence) in the field of `coils`.

    A pose is the centre of mass ``r`` [m] and the unit axis ``e`` (tail to head), both
    world-frame arrays of 3; roll is not part of it (nothing depends on it)."""

    __slots__ = ("coils", "half", "q_m")

    def __init__(self, coils: CoilSet, model: PlantModel) -> None:
        self.coils = coils
        self.q_m = pole_strength(model)
        self.half = 0.5 * model.rod_length

    def poles(self, r: FloatArray, e: FloatArray) -> FloatArray:
        """The head and tail poles r +- (l1/2) e [m], shape (2, 3)."""
        he = self.half * np.asarray(e, dtype=np.float64)
        return np.array([r + he, r - he])

    def fields_at_poles(self, r: FloatArray, e: FloatArray) -> FloatArray:
        """H [A/m per A] of every coil at the head and tail poles: (coils, 2, 3)."""
        c = self.coils
        return coil_fields(self.poles(r, e), c.centres, c.axes, c.radii, c.turns)

    def matrix(self, r: FloatArray, e: FloatArray) -> FloatArray:
        """K(r, e) [N/A; N m/A], shape (6, coils): rows F_x, F_y, F_z, tau_x, tau_y, tau_z
        (world frame, torque about the centre of mass), one column per coil (docs Eq. 9)."""
        h = self.fields_at_poles(r, e)
        q = self.q_m
        force = q * (h[:, 0, :] - h[:, 1, :])
        torque = (self.half * q) * _cross(np.asarray(e, dtype=np.float64), h[:, 0, :] + h[:, 1, :])
        out: FloatArray = np.concatenate([force, torque], axis=1).T
        return out

    def wrench(self, r: FloatArray, e: FloatArray, currents: FloatArray) -> FloatArray:
        """[F; tau] [N; N m] (6,) of the coils at `currents` [A] on the rod at (r, e)."""
        out: FloatArray = self.matrix(r, e) @ np.asarray(currents, dtype=np.float64)
        return out

    def reduced(self, r: FloatArray, e: FloatArray) -> FloatArray:
        """K5 [N/A; N m/A], shape (5, coils): rows F_x, F_y, F_z, tau . p, tau . y' (the
        torques about the rod's pitch axis and its third axis, msbs.sixdof.pose): the
        wrench the coils can exert; the sixth, tau . e, is zero (docs Eq. 10)."""
        k = self.matrix(r, e)
        p, y = rod_frame(np.asarray(e, dtype=np.float64))
        out: FloatArray = np.vstack([k[:3], p @ k[3:], y @ k[3:]])
        return out

    def scaled(self, r: FloatArray, e: FloatArray) -> FloatArray:
        """K5 with its torque rows divided by the pole lever l1/2 [N/A]: every row a force."""
        k5 = self.reduced(r, e)
        k5[3:] /= self.half
        return k5

    def condition_number(self, r: FloatArray, e: FloatArray) -> float:
        """cond(K5 scaled) = sigma_max / sigma_min at (r, e) (docs Eq. 10): 1 is a layout
        that pushes every axis alike; infinite, one that cannot push some axis at all."""
        return float(np.linalg.cond(self.scaled(r, e)))

    def min_norm_currents(self, r: FloatArray, e: FloatArray, demand: FloatArray) -> FloatArray:
        """I = K5^+ w [A]: the smallest currents (2-norm) giving the wrench `demand` (5,)
        = (F_x, F_y, F_z, tau_p, tau_y') [N, N m] at (r, e) (docs Eq. 11; no limits)."""
        pinv = np.asarray(np.linalg.pinv(self.reduced(r, e)), dtype=np.float64)
        out: FloatArray = pinv @ np.asarray(demand, dtype=np.float64)
        return out

    def authority(self, r: FloatArray, e: FloatArray) -> FloatArray:
        """The largest wrench along each of the 5 axes, alone [N, N m], that the minimum-norm
        currents give within every coil's current limit (docs Eq. 12): a lower bound."""
        pinv = np.asarray(np.linalg.pinv(self.reduced(r, e)), dtype=np.float64)
        with np.errstate(divide="ignore"):
            out: FloatArray = np.min(self.coils.i_max[:, None] / np.abs(pinv), axis=0)
        return out

    def pose_jacobian(
        self, r: FloatArray, e: FloatArray, currents: FloatArray, step: float = 1e-6
    ) -> FloatArray:
        """d(K5 I)/d(x, y, z, pitch, yaw) at (r, e) with `currents` [A] held (5 x 5; N/m,
        N/rad, N m/m, N m/rad): the field's passive stiffness (minus it), for the
        linearisation about a pose, by central differences of `step` [m, rad] (docs Eq. 20)."""
        pitch, yaw = angles_from_axis(np.asarray(e, dtype=np.float64))
        cur = np.asarray(currents, dtype=np.float64)
        out = np.empty((5, 5))
        for j in range(5):
            w = []
            for sign in (1.0, -1.0):
                d = np.zeros(5)
                d[j] = sign * step
                rr = np.asarray(r, dtype=np.float64) + d[:3]
                ee = axis_from_angles(pitch + float(d[3]), yaw + float(d[4]))
                w.append(self.reduced(rr, ee) @ cur)
            out[:, j] = (w[0] - w[1]) / (2.0 * step)
        return out

    def energy(
        self, r: FloatArray, e: FloatArray, currents: FloatArray, nodes: int = ENERGY_NODES
    ) -> float:
        """U [J]: the rod's potential energy in the coils' field at `currents` [A] (docs
        Eq. 4), by Gauss-Legendre quadrature with `nodes` nodes along the rod."""
        s, w = np.polynomial.legendre.leggauss(nodes)
        ee = np.asarray(e, dtype=np.float64)
        pts = np.asarray(r, dtype=np.float64) + (self.half * s)[:, None] * ee
        c = self.coils
        h = np.einsum(
            "c,cpk->pk",
            np.asarray(currents, dtype=np.float64),
            coil_fields(pts, c.centres, c.axes, c.radii, c.turns),
        )
        return float(-self.q_m * self.half * np.dot(w, h @ ee))


def volume_poses(settings: SixDofSettings, points: int = 3) -> list[tuple[FloatArray, FloatArray]]:
    """The poses (r, e) of the working volume's grid (docs Section 6): `points` values each
    of x about the stations' midpoint (+- volume_axial), y and z (+- volume_lateral), pitch
    and yaw (+- volume_angle), all combinations."""
    if points < 2:
        raise ValueError(f"points={points!r}: the grid needs at least 2 per axis")
    xc = 0.5 * (settings.head_coils_x + settings.tail_coils_x)
    u = np.linspace(-1.0, 1.0, points)
    out: list[tuple[FloatArray, FloatArray]] = []
    for dx in u * settings.volume_axial:
        for dy in u * settings.volume_lateral:
            for dz in u * settings.volume_lateral:
                for pitch in u * settings.volume_angle:
                    for yaw in u * settings.volume_angle:
                        r = np.array([xc + dx, dy, dz])
                        out.append((r, axis_from_angles(float(pitch), float(yaw))))
    return out


@dataclass(frozen=True)
class LayoutReport:
    """What a coil layout can do (docs Section 6): cond(K5 scaled) over the working volume
    (min, max, at hover), the minimum-norm hover currents [A] against weight, and the
    per-axis authority [N, N m] at hover (F_x, F_y, F_z, tau_p, tau_y')."""

    condition_min: float
    condition_max: float
    condition_hover: float
    hover_currents: FloatArray
    authority: FloatArray
    weight: float

    @property
    def hover_current_max(self) -> float:
        """The largest |I| [A] of the hover currents."""
        return float(np.max(np.abs(self.hover_currents)))


def layout_report(settings: SixDofSettings, points: int = 3) -> LayoutReport:
    """The LayoutReport of `settings` (volume grid of `points` per axis, volume_poses)."""
    wm = WrenchModel(coil_set(settings), settings.model)
    conds = [wm.condition_number(r, e) for r, e in volume_poses(settings, points)]
    hover = np.array([0.5 * (settings.head_coils_x + settings.tail_coils_x), 0.0, 0.0])
    ex = np.array([1.0, 0.0, 0.0])
    weight = settings.model.mass * settings.gravity
    return LayoutReport(
        condition_min=min(conds),
        condition_max=max(conds),
        condition_hover=wm.condition_number(hover, ex),
        hover_currents=wm.min_norm_currents(hover, ex, np.array([0.0, 0.0, weight, 0.0, 0.0])),
        authority=wm.authority(hover, ex),
        weight=weight,
    )


def check_layout(settings: SixDofSettings, points: int = 3) -> LayoutReport:
    """The LayoutReport of `settings`, or ParamError naming what fails: cond(K5 scaled)
    beyond condition_max somewhere in the working volume (an axis the coils can hardly
    push), or hover currents beyond a coil's limit."""
    rep = layout_report(settings, points)
    if not rep.condition_max <= settings.condition_max:
        raise ParamError(
            f"coil layout refused: cond(K) reaches {rep.condition_max:.3g} in the working "
            f"volume, above condition_max={settings.condition_max:g} (an axis the coils "
            "can hardly push: check head_coils_x, tail_coils_x, lateral_offset, lateral_radius)"
        )
    limit = coil_set(settings).i_max
    over = np.abs(rep.hover_currents) > limit
    if np.any(over):
        k = int(np.argmax(np.abs(rep.hover_currents) / limit))
        raise ParamError(
            f"coil layout refused: holding the weight {rep.weight:.3g} N takes "
            f"{rep.hover_currents[k]:.3g} A in coil {k}, beyond its limit {limit[k]:g} A"
        )
    return rep
