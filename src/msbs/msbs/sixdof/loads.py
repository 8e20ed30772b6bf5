"""The 6-DOF run's start pose and external loads (docs/model-6dof.md, Section 13).

The x load is the x-axis plant's disturbance f_d(t) (DISTURBANCE_PARAMS: disturbance,
disturbance_amplitude, ..., msbs.plant.disturbance.make_profile), positive along -x as in
m x'' = F_em - f_d: F_ext,x = -f_d. The other axes' loads act as they are named: a side
force along +y (load_y), a lift along +z (load_z), a pitching moment about the rod's pitch
axis p (load_pitch, positive: head down) and a yawing moment about its third axis y'
(load_yaw). Each is one of the x load's profiles (step, square, random, aero, sine) with its
own amplitude, and shares the x load's start time, period, duty, hold and aero shape; its
random or aero sequence is seeded with disturbance_seed + axis index (1-4), so the axes'
loads are independent. The moments follow the rod: they are applied about p and y' at its
attitude of the period's start.

The start pose: x0 is the x-axis plant's (PLANT_PARAMS); y0, z0, pitch0 and yaw0 are here.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from msbs.params import DISTURBANCE_PARAMS, ParamSpec, ParamTable, Settings, spec
from msbs.plant.disturbance import DisturbanceSettings, Profile, make_profile
from msbs.sixdof.pose import rod_frame

__all__ = [
    "LOAD_AXES",
    "LOAD_PARAMS",
    "START_PARAMS",
    "LoadSettings",
    "Loads",
    "StartSettings",
    "world_loads",
]

FloatArray = NDArray[np.float64]

LOAD_AXES: tuple[tuple[str, str], ...] = (("y", "N"), ("z", "N"), ("pitch", "N m"), ("yaw", "N m"))
_KINDS = DISTURBANCE_PARAMS["disturbance"].choices


def _load_specs() -> tuple[ParamSpec, ...]:
    out: list[ParamSpec] = []
    for axis, unit in LOAD_AXES:
        what = "force" if unit == "N" else "moment"
        out.append(spec(f"load_{axis}", "", "none", None, None, f"{axis} {what} profile", _KINDS))
        out.append(
            spec(
                f"load_{axis}_amplitude",
                unit,
                0.0,
                -20.0,
                20.0,
                f"{axis} {what}: step/square height, random bound, aero mean, sine amplitude",
            )
        )
    return tuple(out)


LOAD_PARAMS = ParamTable(_load_specs())

START_PARAMS = ParamTable(
    (
        spec("y0", "m", 0.0, -0.02, 0.02, "initial y of the rod's centre"),
        spec("z0", "m", 0.0, -0.02, 0.02, "initial z of the rod's centre"),
        spec("pitch0", "rad", 0.0, -0.5, 0.5, "initial pitch"),
        spec("yaw0", "rad", 0.0, -0.5, 0.5, "initial yaw"),
    )
)


@dataclass(frozen=True, slots=True)
class StartSettings(Settings):
    """The start pose besides x0 (START_PARAMS)."""

    TABLE: ClassVar[ParamTable] = START_PARAMS
    y0: float
    z0: float
    pitch0: float
    yaw0: float


@dataclass(frozen=True, slots=True)
class LoadSettings(Settings):
    """Every axis's load (DISTURBANCE_PARAMS for x and the shared shape, LOAD_PARAMS)."""

    TABLE: ClassVar[ParamTable] = DISTURBANCE_PARAMS + LOAD_PARAMS
    x: DisturbanceSettings
    load_y: str
    load_y_amplitude: float
    load_z: str
    load_z_amplitude: float
    load_pitch: str
    load_pitch_amplitude: float
    load_yaw: str
    load_yaw_amplitude: float


class Loads:
    """The external loads of `settings` at time t: ``at(t, e)`` gives (F_ext [N], tau_ext
    [N m]) in the world frame for the rod of axis `e`, and ``axes(t)`` the five loads as
    named (f_d along -x, F_y, F_z, M_pitch, M_yaw)."""

    __slots__ = ("active", "profiles", "quiet")

    def __init__(self, settings: LoadSettings) -> None:
        x = settings.x
        profiles: list[Profile] = [make_profile(x)]
        for j, (axis, _) in enumerate(LOAD_AXES, start=1):
            kind = getattr(settings, f"load_{axis}")
            amp = getattr(settings, f"load_{axis}_amplitude")
            shaped = dataclasses.replace(
                x,
                disturbance=kind,
                disturbance_amplitude=amp,
                disturbance_seed=x.disturbance_seed + j,
            )
            profiles.append(make_profile(shaped))
        self.profiles: tuple[Profile, ...] = tuple(profiles)
        # Axes whose profile is "none": skipped (the loop calls at() every period).
        self.quiet = tuple(
            k == "none"
            for k in (x.disturbance, *(getattr(settings, f"load_{a}") for a, _ in LOAD_AXES))
        )
        self.active = [(j, p) for j, p in enumerate(self.profiles) if not self.quiet[j]]

    def axes(self, t: float) -> list[float]:
        """The five loads at `t` [s], as named (module docstring)."""
        out = [0.0] * 5
        for j, p in self.active:
            out[j] = float(p(t))
        return out

    def at(
        self, t: float, axis: Callable[[], Sequence[float]]
    ) -> tuple[list[float] | None, list[float] | None, list[float]]:
        """(F_ext, tau_ext, the five loads) at `t`; `axis` gives the rod's axis e when a
        moment needs it. None for a force or torque that is zero (the plant's default)."""
        f = self.axes(t)
        force, torque = world_loads(f, axis)
        return force, torque, f


def world_loads(
    f: Sequence[float], axis: Callable[[], Sequence[float]]
) -> tuple[list[float] | None, list[float] | None]:
    """(F_ext [N], tau_ext [N m]) in the world frame of the five loads `f` as named (f_d
    along -x, F_y, F_z, M_pitch, M_yaw; module docstring) on the rod whose axis e
    `axis()` gives (asked only when a moment needs it). None for a force or torque that
    is zero (the plant's default)."""
    force = None if f[0] == 0.0 and f[1] == 0.0 and f[2] == 0.0 else [-f[0], f[1], f[2]]
    torque = None
    if f[3] != 0.0 or f[4] != 0.0:
        # The rod frame (msbs.sixdof.pose.rod_frame) in floats: p = z x e / |.|,
        # y' = e x p.
        ex, ey, ez = axis()
        n = math.hypot(ex, ey)
        if n < 1e-9:
            rod_frame(np.array([ex, ey, ez]))  # raises: a vertical rod has no pitch axis
        px, py = -ey / n, ex / n
        yx, yy, yz = -ez * py, ez * px, ex * py - ey * px
        mp, my = f[3], f[4]
        torque = [mp * px + my * yx, mp * py + my * yy, my * yz]
    return force, torque
