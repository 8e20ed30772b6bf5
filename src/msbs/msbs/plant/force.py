"""Electromagnetic force on the magnet rod (paper Eqs. 2-9, model page Section 1).

`F_coil(y, I)` is the force of one air-core coil on a rod whose centre is at distance y
from the coil plane (Eq. 9). The two x coils carry one current in anti-series, so the
force is linear in I: F_em(x, I) = g(x) I with g(x) = F_coil(x, 1) - F_coil(x - d, 1).
g < 0 across the gap: a positive current pushes the rod towards coil 0.

`PlantModel` is the model of the plant that a block carries (the force law's rod and
coil geometry and the suspended mass, MODEL_PARAMS): the plant's own, or the
estimator's and controller's, which may differ from it.

The physical range of the rod's centre is the open gap between the coil planes,
0 < x < d (`ForceLaw.in_gap`): the plant's stops are there (msbs.plant.model), and a
position outside it is invalid to the estimator and the controller alike.
`ForceLaw.peak_gain` is the largest |g(x)| over that gap, so `peak_gain() * i_max` is the
largest force the coils can exert on the rod: the bound of a plausible disturbance
estimate (msbs.estimation.estimators).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from msbs.params import MODEL_PARAMS, ParamTable, Settings

# Grid points of ForceLaw.peak_gain over the gap: g(x) is smooth on the scale of the rod
# and coil radii (>= 5 mm in the presets), so a 2001-point grid (0.12-0.16 mm steps
# there) finds its peak to well under 0.1 %, far inside any margin laid on it.
PEAK_GRID = 2001


@dataclass(frozen=True, slots=True)
class PlantModel(Settings):
    """Rod, coils and mass (MODEL_PARAMS; units and ranges there): what g(x) and m are.

    ``PlantModel.from_table("rig")`` gives the rig's; ``from_values(values)`` picks it
    from a node's or a run's values."""

    TABLE: ClassVar[ParamTable] = MODEL_PARAMS
    mass: float
    rod_length: float
    rod_radius: float
    remanence: float
    turns: int
    coil_radius: float
    coil_distance: float
    coil_mode: str


class ForceLaw:
    """g(x) for the coil pair (or coil 0 alone in `single` mode), in N/A (Eqs. 2-9)."""

    __slots__ = ("a2sq", "c1", "d", "half", "single")

    def __init__(self, model: PlantModel) -> None:
        l1 = model.rod_length
        a1 = model.rod_radius
        a2 = model.coil_radius
        self.c1 = (
            math.sqrt(a1 * a1 + l1 * l1)
            * model.remanence
            * float(model.turns)
            * math.pi
            * a1
            * a1
            * a2
            * a2
            / l1
        )
        self.half = l1 / 2.0
        self.a2sq = a2 * a2
        self.d = model.coil_distance
        self.single = model.coil_mode == "single"

    def coil(self, y: float) -> float:
        """Force of one coil per ampere on a rod at distance y from its plane (Eq. 9)."""
        a = y + self.half
        b = y - self.half
        # Annotated: typeshed types float ** float as Any (a negative base gives complex).
        near: float = (a * a + self.a2sq) ** -1.5
        far: float = (b * b + self.a2sq) ** -1.5
        return self.c1 * (near - far)

    def gain(self, x: float) -> float:
        """g(x) [N/A]: F_em = g(x) I."""
        if self.single:
            return self.coil(x)
        return self.coil(x) - self.coil(x - self.d)

    def force(self, x: float, current: float) -> float:
        """F_em(x, I) = g(x) I [N] (Eq. 11's electromagnetic term)."""
        return self.gain(x) * current

    def in_gap(self, x: float) -> bool:
        """True when position `x` [m] lies in the gap between the coil planes, 0 < x < d:
        the rod's physical range (the plant's stops). NaN is outside."""
        return 0.0 < x < self.d

    def peak_gain(self) -> float:
        """The largest |g(x)| [N/A] over the gap (0, d), on a grid of PEAK_GRID points (a
        calibrated law's correction included): times i_max, the largest force the coils
        can exert on the rod."""
        d = self.d
        n = PEAK_GRID
        # Every point strictly inside the coil planes (the gap is open).
        return max(abs(self.gain(d * j / (n + 1))) for j in range(1, n + 1))
