"""The ten coils of the 6-DOF model: where they are, which way they face, their windings and
circuits (docs/model-6dof.md, Section 2; the seed's Section 2 and Fig. 1 give the numbering).

Frame: x along the x coils' common axis, from coil 0's plane towards coil 9 (the x-axis
model's x); z up (gravity along -z); y = z x x, to the left looking along +x. The rod's
head is its +x end.

- coil 0: centre (0, 0, 0), axis +x; coil 9: centre (d, 0, 0), axis -x (the x-axis pair);
- head station x_h = head_coils_x: coil 1 above (0, 0, +s) facing down, coil 3 below facing
  up, coil 2 left (0, +s, 0) facing right, coil 4 right facing left;
- tail station x_t = tail_coils_x: coils 5 (above), 7 (below), 6 (left), 8 (right) alike;

with s = lateral_offset. Every axis points from the coil towards the rod's axis, and a
positive current makes the field at the coil's centre point along it. With that sign the
anti-series pair of the x-axis model is coils 0 and 9 at one and the same current I:
their columns of K(pose) add up to the x-axis g(x) (msbs.plant.force, Eq. 9).

Each coil is its own RL circuit behind its own chopper (|u| <= u_max, |I| <= its limit):
the x coils' inductance, resistance and limit are the x-axis plant's, the lateral coils'
their own parameters (msbs.sixdof.params).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from msbs.sixdof.params import SixDofSettings

__all__ = [
    "COILS",
    "COIL_NAMES",
    "MU0",
    "WINDING_RADIUS",
    "CoilSet",
    "air_core_inductance",
    "coil_set",
    "scaled_resistance",
]

FloatArray = NDArray[np.float64]

COILS = 10
COIL_NAMES: tuple[str, ...] = (
    "x-front",  # 0: coil 0, at x = 0
    "head-up",  # 1: above the head, facing down
    "head-left",  # 2
    "head-down",  # 3: below the head, facing up
    "head-right",  # 4
    "tail-up",  # 5
    "tail-left",  # 6
    "tail-down",  # 7
    "tail-right",  # 8
    "x-back",  # 9: coil 9, at x = d
)
MU0 = 4e-7 * math.pi
# The winding's cross-section radius b that makes the air-core estimate give the seed's x
# coils' inductance: 10.20 mm (paper-sim, 48 mH) and 10.24 mm (rig, 10 mH).
WINDING_RADIUS = 0.0102

# Lateral coil placement (station, unit direction from the rod's axis to the coil centre),
# in coil order 1-8: the coil's axis is minus that direction (it faces the rod).
_LATERAL: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("head", (0.0, 0.0, 1.0)),
    ("head", (0.0, 1.0, 0.0)),
    ("head", (0.0, 0.0, -1.0)),
    ("head", (0.0, -1.0, 0.0)),
    ("tail", (0.0, 0.0, 1.0)),
    ("tail", (0.0, 1.0, 0.0)),
    ("tail", (0.0, 0.0, -1.0)),
    ("tail", (0.0, -1.0, 0.0)),
)


@dataclass(frozen=True)
class CoilSet:
    """Geometry and circuits of the coils, one row per coil (in coil order 0-9).

    centres (c, 3) [m]; axes (c, 3), unit; radii (c,) [m]; turns (c,); inductance (c,) [H];
    resistance (c,) [ohm]; u_max (c,) [V]; i_max (c,) [A]; names (c,)."""

    centres: FloatArray
    axes: FloatArray
    radii: FloatArray
    turns: FloatArray
    inductance: FloatArray
    resistance: FloatArray
    u_max: FloatArray
    i_max: FloatArray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        n = len(self.names)
        for name in ("centres", "axes"):
            if getattr(self, name).shape != (n, 3):
                raise ValueError(f"CoilSet.{name} must have shape ({n}, 3)")
        for name in ("radii", "turns", "inductance", "resistance", "u_max", "i_max"):
            value = getattr(self, name)
            if value.shape != (n,) or not np.all(value > 0.0):
                raise ValueError(f"CoilSet.{name} must be {n} positive values, got {value!r}")
        if not np.allclose(np.linalg.norm(self.axes, axis=1), 1.0):
            raise ValueError("CoilSet.axes must be unit vectors")

    @property
    def count(self) -> int:
        """The number of coils."""
        return len(self.names)


def coil_set(settings: SixDofSettings) -> CoilSet:
    """The ten coils of `settings` (the table of docs Section 2): x coils from the x-axis model,
    lateral coils at the head and tail stations."""
    model = settings.model
    s = settings.lateral_offset
    station = {"head": settings.head_coils_x, "tail": settings.tail_coils_x}
    centres = [(0.0, 0.0, 0.0)]
    axes = [(1.0, 0.0, 0.0)]
    for where, (_, dy, dz) in _LATERAL:
        centres.append((station[where], s * dy, s * dz))
        axes.append((0.0, -dy, -dz))
    centres.append((model.coil_distance, 0.0, 0.0))
    axes.append((-1.0, 0.0, 0.0))
    x_coil = (0, COILS - 1)

    def per_coil(x_value: float, lateral_value: float) -> FloatArray:
        return np.array([x_value if k in x_coil else lateral_value for k in range(COILS)])

    return CoilSet(
        centres=np.array(centres),
        axes=np.array(axes),
        radii=per_coil(model.coil_radius, settings.lateral_radius),
        turns=per_coil(float(model.turns), float(settings.lateral_turns)),
        inductance=per_coil(settings.inductance, settings.lateral_inductance),
        resistance=per_coil(settings.resistance, settings.lateral_resistance),
        u_max=per_coil(settings.u_max, settings.u_max),
        i_max=per_coil(settings.i_max, settings.lateral_i_max),
        names=COIL_NAMES,
    )


def air_core_inductance(turns: float, radius: float, winding_radius: float) -> float:
    """L [H] of a thin air-core ring winding: mu0 N^2 a (ln(8 a / b) - 2) (docs Eq. 17),
    for `turns` N, ring `radius` a [m] and winding cross-section radius b [m] (b << a)."""
    if not 0.0 < winding_radius < radius:
        raise ValueError(f"winding_radius={winding_radius!r} must lie in (0, radius={radius!r})")
    return MU0 * turns * turns * radius * (math.log(8.0 * radius / winding_radius) - 2.0)


def scaled_resistance(
    resistance: float, turns: float, radius: float, ref_turns: float, ref_radius: float
) -> float:
    """R [ohm] of a winding of `turns` and `radius` [m] of the same wire as a reference
    winding (`resistance`, `ref_turns`, `ref_radius`): R scales with the wire length N a
    (docs Eq. 18)."""
    return resistance * (turns * radius) / (ref_turns * ref_radius)
