"""Position/current double-loop controller (paper Eq. 16 as read on the model page).

    e     = r - y
    i_ref = s (k_p e + k_i int e dt - k_d v_hat)     s = sign g(r): the coil pair's force
    u     = k_c (i_ref - I) + R_hat I                 direction (g < 0 on the gap)

with the derivative on the low-passed measured velocity, |i_ref| <= i_ref_limit,
|u| <= u_max, and conditional integration (no integration while an output limit holds
and the error would push further into it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from msbs_core.filters import LowPass
from msbs_core.force import ForceLaw


class DoubleLoop:
    __slots__ = ("law", "dt", "r", "k_p", "k_i", "k_d", "k_c", "r_hat", "i_lim", "u_max",
                 "sign", "vel", "y_prev", "integral", "i_ref", "u", "saturated")

    def __init__(self, p: Mapping[str, object]) -> None:
        self.law = ForceLaw(p)
        self.dt = float(p["control_period"])  # type: ignore[arg-type]
        self.vel = LowPass(float(p["d_cutoff"]), self.dt)  # type: ignore[arg-type]
        self.integral = 0.0
        self.y_prev = math.nan
        self.i_ref = 0.0
        self.u = 0.0
        self.saturated = False
        self.configure(p)

    def configure(self, p: Mapping[str, object]) -> None:
        """Apply new gains and limits without losing the loop state (run-time changes)."""
        self.r = float(p["target"])  # type: ignore[arg-type]
        self.k_p = float(p["k_p"])  # type: ignore[arg-type]
        self.k_i = float(p["k_i"])  # type: ignore[arg-type]
        self.k_d = float(p["k_d"])  # type: ignore[arg-type]
        self.k_c = float(p["k_c"])  # type: ignore[arg-type]
        self.r_hat = float(p["r_hat"])  # type: ignore[arg-type]
        self.i_lim = float(p["i_ref_limit"])  # type: ignore[arg-type]
        self.u_max = float(p["u_max"])  # type: ignore[arg-type]
        g = self.law.gain(self.r)
        self.sign = -1.0 if g < 0.0 else 1.0

    def restart(self) -> None:
        """Forget the velocity history (after a gap in the data); keep the integral."""
        self.y_prev = math.nan
        self.vel.primed = False

    def update(self, y: float, current: float, i_extra: float = 0.0, u_extra: float = 0.0
               ) -> float:
        """One control step; `i_extra`/`u_extra` add compensation to i_ref / u."""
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
