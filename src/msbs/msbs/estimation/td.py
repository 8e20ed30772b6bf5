"""Han's tracking differentiator (paper Eqs. 19-20, model page Section 4).

    x1(k+1) = x1(k) + h x2(k)
    x2(k+1) = x2(k) + h fh(x1(k) - y(k), x2(k))

fh is Han's time-optimal synthesis function `fhan` with speed factor r0 and filter
step h0. With h0 = h (the paper) the TD is deadbeat for small errors; h0 = n0 h, n0 > 1
slows the small-signal response to about h0 and so filters sensor noise.
"""

from __future__ import annotations

import math


def fhan(e: float, x2: float, r0: float, h0: float) -> float:
    """Han's time-optimal synthesis function of (e, x2), speed factor r0, filter step h0.

    Odd: fhan(-e, -x2) = -fhan(e, x2).
    """
    d = r0 * h0
    d0 = h0 * d
    y0 = e + h0 * x2
    if y0 > d0 or y0 < -d0:
        a0 = math.sqrt(d * d + 8.0 * r0 * abs(y0))
        a = x2 + 0.5 * (a0 - d) * (1.0 if y0 > 0.0 else -1.0)
    else:
        a = x2 + y0 / h0
    if a > d:
        return -r0
    if a < -d:
        return r0
    return -r0 * a / d


class TrackingDifferentiator:
    """Tracks a sampled signal y with x1 and estimates its derivative with x2."""

    __slots__ = ("fh", "h", "h0", "primed", "r0", "x1", "x2")

    def __init__(self, r0: float, h: float, h0: float | None = None) -> None:
        if r0 <= 0.0 or h <= 0.0:
            raise ValueError(f"TD needs r0 > 0 and h > 0, got r0={r0}, h={h}")
        self.r0 = r0
        self.h = h
        self.h0 = h if h0 is None else h0
        self.x1 = 0.0
        self.x2 = 0.0
        self.fh = 0.0
        self.primed = False

    def reset(self, y: float) -> None:
        """Start tracking at `y` with zero slope."""
        self.x1 = y
        self.x2 = 0.0
        self.fh = 0.0
        self.primed = True

    def update(self, y: float) -> float:
        """Take sample y(k), advance to k+1; returns fh (the acceleration estimate)."""
        if not self.primed:
            self.reset(y)
        fh = fhan(self.x1 - y, self.x2, self.r0, self.h0)
        self.x1 += self.h * self.x2
        self.x2 += self.h * fh
        self.fh = fh
        return fh
