"""Electromagnetic force on the magnet rod (paper Eqs. 2-9, model page Section 1).

`F_coil(y, I)` is the force of one air-core coil on a rod whose centre is at distance y
from the coil plane (Eq. 9). The two x coils carry one current in anti-series, so the
force is linear in I: F_em(x, I) = g(x) I with g(x) = F_coil(x, 1) - F_coil(x - d, 1).
g < 0 across the gap: a positive current pushes the rod towards coil 0.

`PlantModel` is the model of the plant that a block carries (the force law's rod and
coil geometry and the suspended mass, MODEL_PARAMS): the plant's own, or the
estimator's and controller's, which may differ from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from msbs_core.params import MODEL_PARAMS, ParamTable, Settings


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
