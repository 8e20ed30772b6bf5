"""Position/current double-loop controller (paper Eq. 16 as read on the model page).

    e     = r - y
    i_ref = s (k_p e + k_i int e dt - k_d v_hat)     s = sign g(r): the coil pair's force
    u     = k_c (i_ref - I) + R_hat I                 direction (g < 0 on the gap)

with the derivative on the low-passed measured velocity, |i_ref| <= i_ref_limit,
|u| <= u_max, and conditional integration (no integration while an output limit holds
and the error would push further into it).

``DoubleLoop(Gains.from_table("paper-sim"), law, dt)``; ``update(y, current)`` is one
step (the order of every core's update: msbs.control.dfcf).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from msbs.control.params import CONTROLLER_PARAMS
from msbs.filters import LowPass
from msbs.params import ParamTable, Settings
from msbs.plant.force import ForceLaw


@dataclass(frozen=True, slots=True)
class Gains(Settings):
    """The double loop's target, gains and limits (Eq. 16; CONTROLLER_PARAMS holds their
    units, defaults and ranges): ``Gains.from_table("rig", {"k_p": 600.0})``."""

    TABLE: ClassVar[ParamTable] = CONTROLLER_PARAMS
    target: float
    k_p: float
    k_i: float
    k_d: float
    k_c: float
    r_hat: float
    d_cutoff: float
    i_ref_limit: float
    u_max: float


class DoubleLoop:
    """Position loop (PID on the measured position) around the current loop (Eq. 16).

    Holds the loop state: the integral of e, the low-passed velocity, and after each step
    the current reference ``i_ref`` [A], the voltage ``u`` [V] and ``saturated``."""

    __slots__ = (
        "dt",
        "i_lim",
        "i_ref",
        "integral",
        "k_c",
        "k_d",
        "k_i",
        "k_p",
        "law",
        "r",
        "r_hat",
        "saturated",
        "sign",
        "u",
        "u_max",
        "vel",
        "y_prev",
    )

    def __init__(self, gains: Gains, law: ForceLaw, dt: float) -> None:
        self.law = law
        self.dt = dt
        self.vel = LowPass(gains.d_cutoff, dt)  # fixed at start (a node's FIXED parameter)
        self.integral = 0.0
        self.y_prev = math.nan
        self.i_ref = 0.0
        self.u = 0.0
        self.saturated = False
        self.configure(gains)

    def configure(self, gains: Gains) -> None:
        """Apply new gains and limits without losing the loop state (run-time changes)."""
        self.r = gains.target
        self.k_p = gains.k_p
        self.k_i = gains.k_i
        self.k_d = gains.k_d
        self.k_c = gains.k_c
        self.r_hat = gains.r_hat
        self.i_lim = gains.i_ref_limit
        self.u_max = gains.u_max
        g = self.law.gain(self.r)
        self.sign = -1.0 if g < 0.0 else 1.0

    def restart(self) -> None:
        """Forget the velocity history (after a gap in the data); keep the integral."""
        self.y_prev = math.nan
        self.vel.primed = False

    def update(self, y: float, current: float, i_extra: float = 0.0, u_extra: float = 0.0) -> float:
        """One control step from position `y` [m] and coil current `current` [A]; returns
        the voltage u [V]. `i_extra` [A] / `u_extra` [V] add compensation to i_ref / u."""
        dt = self.dt
        e = self.r - y
        if self.y_prev == self.y_prev:  # not NaN: a velocity sample exists
            v = self.vel.update((y - self.y_prev) / dt)
        else:
            v = self.vel.update(0.0)
        self.y_prev = y
        s = self.sign
        i_pid = s * (self.k_p * e + self.k_i * self.integral - self.k_d * v)
        i_ref = i_pid + i_extra
        lim = self.i_lim
        i_sat = 1.0 if i_ref > lim else -1.0 if i_ref < -lim else 0.0
        if i_sat:
            i_ref = lim * i_sat
        u = self.k_c * (i_ref - current) + self.r_hat * current + u_extra
        um = self.u_max
        u_sat = 1.0 if u > um else -1.0 if u < -um else 0.0
        if u_sat:
            u = um * u_sat
        # Integration raises i_ref (and u, for k_c > 0) along s*e: skip it into a limit.
        push = s * e
        if not ((i_sat or u_sat) and push * (i_sat or u_sat) > 0.0):
            self.integral += e * dt
        self.i_ref = i_ref
        self.u = u
        self.saturated = bool(u_sat)
        return u
