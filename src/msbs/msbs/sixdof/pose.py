"""Attitude conventions of the 6-DOF model (docs/model-6dof.md, Section 5).

The rod's attitude is a unit quaternion q = (w, x, y, z) rotating body vectors into the
world frame (msbs.sixdof.coils gives the world frame); the body x axis is the rod's
axis e, from tail to head. The angles a sensor and a controller use are the pitch theta
(about y) and yaw psi (about z) of e, in the z-y-x order (**assumption**, docs Section 5):

    e = (cos psi cos theta, sin psi cos theta, -sin theta)        (docs Eq. 13)

so a positive pitch lowers the head. The rod frame (e, p, y') is e, the pitch axis
p = (z x e) / |z x e| (rotating about it changes theta alone) and y' = e x p (at zero
pitch, z). Roll, the rotation about e, changes nothing the field sees (docs Section 4).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "angles_from_axis",
    "axis_from_angles",
    "quat_from_angles",
    "quat_multiply",
    "rod_axis",
    "rod_frame",
    "rotation_matrix",
]

FloatArray = NDArray[np.float64]


def quat_multiply(p: FloatArray, q: FloatArray) -> FloatArray:
    """The Hamilton product p q of quaternions (w, x, y, z)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def rotation_matrix(q: FloatArray) -> FloatArray:
    """The 3 x 3 matrix of unit quaternion `q` (w, x, y, z): body to world."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rod_axis(q: FloatArray) -> FloatArray:
    """The rod's axis e (tail to head) in the world frame: the body x axis of `q`."""
    w, x, y, z = q
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def quat_from_angles(pitch: float, yaw: float, roll: float = 0.0) -> FloatArray:
    """The quaternion of yaw about z, then pitch about the new y, then roll about e [rad]."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )


def axis_from_angles(pitch: float, yaw: float) -> FloatArray:
    """The rod's axis e at `pitch` and `yaw` [rad] (docs Eq. 13)."""
    cp = math.cos(pitch)
    return np.array([math.cos(yaw) * cp, math.sin(yaw) * cp, -math.sin(pitch)])


def angles_from_axis(e: FloatArray) -> tuple[float, float]:
    """(pitch, yaw) [rad] of the rod's axis `e` (docs Eq. 13 inverted)."""
    ex, ey, ez = (float(v) for v in e)
    return math.atan2(-ez, math.hypot(ex, ey)), math.atan2(ey, ex)


def rod_frame(e: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(p, y'): the pitch axis and the third axis of the rod frame of axis `e` (unit).

    ValueError for a vertical rod, where pitch and yaw are undefined."""
    p = np.array([-float(e[1]), float(e[0]), 0.0])
    norm = math.hypot(float(p[0]), float(p[1]))
    if norm < 1e-9:
        raise ValueError(f"rod axis {e!r} is vertical: pitch and yaw are undefined")
    p /= norm
    return p, np.cross(e, p)
