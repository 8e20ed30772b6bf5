"""Electromagnetic force on the magnet rod (paper Eqs. 2-9, model page Section 1).

`F_coil(y, I)` is the force of one air-core coil on a rod whose centre is at distance y
from the coil plane (Eq. 9). The two x coils carry one current in anti-series, so the
force is linear in I: F_em(x, I) = g(x) I with g(x) = F_coil(x, 1) - F_coil(x - d, 1).
g < 0 across the gap: a positive current pushes the rod towards coil 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping


class ForceLaw:
    """g(x) for the coil pair (or coil 0 alone in `single` mode), in N/A."""

    __slots__ = ("c1", "half", "a2sq", "d", "single")

    def __init__(self, p: Mapping[str, object]) -> None:
        l1 = float(p["rod_length"])
        a1 = float(p["rod_radius"])
        a2 = float(p["coil_radius"])
        self.c1 = (math.sqrt(a1 * a1 + l1 * l1) * float(p["remanence"]) * float(p["turns"])
                   * math.pi * a1 * a1 * a2 * a2 / l1)
        self.half = l1 / 2.0
        self.a2sq = a2 * a2
        self.d = float(p["coil_distance"])
        self.single = p["coil_mode"] == "single"

    def coil(self, y: float) -> float:
        """Force of one coil per ampere on a rod at distance y from its plane (Eq. 9)."""
        a = y + self.half
        b = y - self.half
        return self.c1 * ((a * a + self.a2sq) ** -1.5 - (b * b + self.a2sq) ** -1.5)

    def gain(self, x: float) -> float:
        """g(x) [N/A]: F_em = g(x) I."""
        if self.single:
            return self.coil(x)
        return self.coil(x) - self.coil(x - self.d)

    def force(self, x: float, current: float) -> float:
        return self.gain(x) * current
