"""Coil circuit and rigid body of the x axis (Eqs. 10-14), with the rig's saturations.

State: position x [m], velocity v [m/s], coil current I [A].

    x' = v,   v' = (g(x) I - f_d) / m,   I' = (u - R I) / L

The voltage is held constant over a control period (zero-order hold, as the chopper
applies it). The step uses classical RK4 with `substeps` substeps: the fastest mode is
the closed current loop (k_c / L, about 100 rad/s in the presets), so at T_s = 0.5 ms
even one substep keeps the local error near (w h)^5 / 120 ~ 1e-10; two give margin for
stiffer user gains and the nonlinear g(x). The chopper clamps |u| <= u_max and the
current limit stops dI/dt from pushing |I| beyond i_max.

If the rod leaves the gap between the coil planes it rests on the stop there (v = 0) and
`in_gap` goes false for good, so a simulator never integrates a lost model to infinity.

Like every core's update, `step` takes its signals in the loop's order and nothing else:
the voltage u [V] the controller commanded, then the disturbance f_d [N] (the rule is in
msbs.control.dfcf's module docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from msbs.params import PLANT_PARAMS, ParamTable, Settings
from msbs.plant.force import ForceLaw, PlantModel


@dataclass(frozen=True, slots=True)
class PlantSettings(Settings):
    """The plant's physics (PLANT_PARAMS: units, defaults and ranges there): its model
    (force law and mass), coil, supply and current limits, start position, integrator.

    ``PlantSettings.from_table("paper-sim", {"x0": 0.12})`` builds one."""

    TABLE: ClassVar[ParamTable] = PLANT_PARAMS
    model: PlantModel
    control_period: float
    inductance: float
    resistance: float
    u_max: float
    i_max: float
    x0: float
    substeps: int


class Plant:
    """The simulated axial axis: coil current and rigid body (Eqs. 10-14), RK4 with ZOH.

    ``Plant(PlantSettings.from_table("paper-sim"))`` starts at rest at ``x0``; each
    ``step(u, f_d)`` advances one control period. State: ``x`` [m], ``v`` [m/s], ``i``
    [A], step count ``k``; ``in_gap`` goes false for good when the rod leaves the gap."""

    __slots__ = (
        "L",
        "R",
        "dt",
        "f_d",
        "h",
        "i",
        "i_max",
        "in_gap",
        "k",
        "law",
        "m",
        "n",
        "settings",
        "u",
        "u_max",
        "v",
        "x",
        "x_hi",
        "x_lo",
    )

    def __init__(self, settings: PlantSettings) -> None:
        self.settings = settings
        self.law = ForceLaw(settings.model)
        self.m = settings.model.mass
        self.L = settings.inductance
        self.R = settings.resistance
        self.u_max = settings.u_max
        self.i_max = settings.i_max
        self.dt = settings.control_period
        self.n = settings.substeps
        self.h = self.dt / self.n
        self.x_lo = 0.0
        self.x_hi = self.law.d
        self.reset(settings.x0)

    def reset(self, x0: float) -> None:
        """At rest at position `x0` [m], no current, step 0."""
        self.x = x0
        self.v = 0.0
        self.i = 0.0
        self.u = 0.0
        self.f_d = 0.0
        self.k = 0
        self.in_gap = self.x_lo < x0 < self.x_hi

    @property
    def t(self) -> float:
        """Simulated time k T_s [s]."""
        return self.k * self.dt

    @property
    def em_force(self) -> float:
        """F_em = g(x) I [N] (Eq. 11)."""
        return self.law.gain(self.x) * self.i

    @property
    def current_limited(self) -> bool:
        """True while the coil current sits at the limit i_max."""
        return abs(self.i) >= self.i_max * (1.0 - 1e-9)

    def step(self, u: float, f_d: float) -> None:
        """Advance one control period with coil voltage `u` held and disturbance `f_d`."""
        if not math.isfinite(u):
            raise ValueError(f"coil voltage must be finite, got {u!r}")
        if not math.isfinite(f_d):
            raise ValueError(f"disturbance force must be finite, got {f_d!r}")
        um = self.u_max
        u = um if u > um else -um if u < -um else u
        self.u = u
        self.f_d = f_d
        self.k += 1
        if not self.in_gap:
            self.i = self._current_only(u)
            return
        gain = self.law.gain
        inv_m = 1.0 / self.m
        inv_l = 1.0 / self.L
        r = self.R
        imax = self.i_max
        h = self.h
        h2 = 0.5 * h
        x, v, i = self.x, self.v, self.i
        for _ in range(self.n):
            a1 = (gain(x) * i - f_d) * inv_m
            c1 = _di(u, r, inv_l, imax, i)
            x2, v2, i2 = x + h2 * v, v + h2 * a1, i + h2 * c1
            a2 = (gain(x2) * i2 - f_d) * inv_m
            c2 = _di(u, r, inv_l, imax, i2)
            x3, v3, i3 = x + h2 * v2, v + h2 * a2, i + h2 * c2
            a3 = (gain(x3) * i3 - f_d) * inv_m
            c3 = _di(u, r, inv_l, imax, i3)
            x4, v4, i4 = x + h * v3, v + h * a3, i + h * c3
            a4 = (gain(x4) * i4 - f_d) * inv_m
            c4 = _di(u, r, inv_l, imax, i4)
            x += h * (v + 2.0 * v2 + 2.0 * v3 + v4) / 6.0
            v += h * (a1 + 2.0 * a2 + 2.0 * a3 + a4) / 6.0
            i += h * (c1 + 2.0 * c2 + 2.0 * c3 + c4) / 6.0
            i = imax if i > imax else -imax if i < -imax else i
        if not (self.x_lo < x < self.x_hi) or not math.isfinite(x):
            self.in_gap = False
            x = self.x_lo if x <= self.x_lo or not math.isfinite(x) else self.x_hi
            v = 0.0
        self.x, self.v, self.i = x, v, i

    def _current_only(self, u: float) -> float:
        """Exact RL response over one period (the rod rests on a stop)."""
        i_inf = u / self.R
        i = i_inf + (self.i - i_inf) * math.exp(-self.R * self.dt / self.L)
        return max(-self.i_max, min(self.i_max, i))


def _di(u: float, r: float, inv_l: float, imax: float, i: float) -> float:
    """dI/dt of the coil; the chopper's current limit stops it pushing |I| past i_max."""
    d = (u - r * i) * inv_l
    if (i >= imax and d > 0.0) or (i <= -imax and d < 0.0):
        return 0.0
    return d
