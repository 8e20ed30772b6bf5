"""Magnetic field of a circular coil anywhere in space (docs/model-6dof.md, Section 3).

A coil of N turns and radius a, carrying I, is modelled as one thin circular loop of N I
ampere-turns (the x-axis model's "equivalent radius", paper Eq. 3). In the coil's own
cylindrical frame (axial coordinate z from its centre along its axis, distance rho from
the axis), with alpha^2 = (a + rho)^2 + z^2, beta^2 = (a - rho)^2 + z^2 and the
parameter m = 1 - beta^2 / alpha^2 = 4 a rho / alpha^2 of the complete elliptic integrals
K(m), E(m) (msbs.sixdof.elliptic, bit for bit ``scipy.special.ellipk`` and ``ellipe``,
which take m), the field intensity is
(Eqs. 6-7 of the docs page):

    H_z   = N I / (2 pi alpha) * [K + (a^2 - rho^2 - z^2) / beta^2 * E]
    H_rho = N I z / (2 pi rho alpha) * [-K + (a^2 + rho^2 + z^2) / beta^2 * E]

Both brackets cancel as rho -> 0 (H_rho divides by rho), so within a small distance of the
axis (rho < AXIS_SERIES * sqrt(a^2 + z^2)) the field is taken from the series of an
axisymmetric potential about the on-axis field H0(z) = N I a^2 / (2 (a^2 + z^2)^(3/2))
(paper Eq. 3; Eq. 8 of the docs page):

    H_z       = H0 - rho^2 / 4 H0'' + rho^4 / 64 H0''''
    H_rho/rho = -H0' / 2 + rho^2 / 16 H0'''

Every function here gives the field per ampere (A/m per A): the field is linear in the
current, which is what makes the wrench K(pose) I (msbs.sixdof.wrench). The field
is singular on the winding itself (rho = a, z = 0); the rod's stops keep it far from there.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from msbs.sixdof.elliptic import ellipe, ellipk

__all__ = [
    "AXIS_SERIES",
    "coil_fields",
    "loop_field",
    "loop_field_local",
    "on_axis_field",
]

FloatArray = NDArray[np.float64]

# Below rho / sqrt(a^2 + z^2) = 1e-3 the elliptic brackets lose about log10(1/m) ~ 3 of
# 16 digits to cancellation, and the series' first neglected terms are (rho/R)^4 ~ 1e-12
# of the field: both far below what any check or the dynamics resolve.
AXIS_SERIES = 1e-3


def on_axis_field(z: FloatArray | float, radius: float, turns: float) -> FloatArray:
    """H0(z) [A/m per A] on the axis of a loop of `turns` turns and `radius` [m] at axial
    distance `z` [m] from its centre (paper Eq. 3; docs Eq. 5)."""
    zz = np.asarray(z, dtype=np.float64)
    out: FloatArray = 0.5 * turns * radius * radius * (radius * radius + zz * zz) ** -1.5
    return out


def loop_field_local(
    rho: FloatArray, z: FloatArray, radius: FloatArray | float, turns: FloatArray | float
) -> tuple[FloatArray, FloatArray]:
    """(H_z, H_rho / rho) [A/m per A, A/m^2 per A] of loops at distance `rho` [m] from
    their axes and axial distance `z` [m] from their centres (docs Eqs. 6-8).

    Arrays broadcast against each other. H_rho / rho rather than H_rho: it stays finite on
    the axis, and the field vector is H_z n + (H_rho / rho) rho_vec with no division."""
    rho = np.asarray(rho, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)
    a = np.asarray(radius, dtype=np.float64)
    n = np.asarray(turns, dtype=np.float64)
    a2 = a * a
    z2 = z * z
    rho2 = rho * rho
    s = a2 + z2
    near = rho2 < (AXIS_SERIES * AXIS_SERIES) * s
    any_near = bool(near.any())
    all_near = any_near and bool(near.all())
    if all_near:
        hz, hr = _axis_series(rho2, z, z2, a2, s, n)
        return hz, hr
    # The elliptic branch with rho moved to a/2 where the series takes over (off the axis
    # and off the winding, so it never divides by zero; its value there is discarded).
    rho_e = np.where(near, 0.5 * a, rho) if any_near else rho
    rho_e2 = rho_e * rho_e
    alpha2 = (a + rho_e) ** 2 + z2
    beta2 = (a - rho_e) ** 2 + z2
    m = 4.0 * a * rho_e / alpha2
    kk: FloatArray = ellipk(m)
    ee: FloatArray = ellipe(m)
    c = n / (2.0 * math.pi * np.sqrt(alpha2))
    e_b = ee / beta2
    hz = c * (kk + (a2 - rho_e2 - z2) * e_b)
    hr = c * z / rho_e2 * ((a2 + rho_e2 + z2) * e_b - kk)
    if any_near:
        hz_s, hr_s = _axis_series(rho2, z, z2, a2, s, n)
        hz = np.where(near, hz_s, hz)
        hr = np.where(near, hr_s, hr)
    return hz, hr


def _axis_series(
    rho2: FloatArray, z: FloatArray, z2: FloatArray, a2: FloatArray, s: FloatArray, n: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(H_z, H_rho / rho) from the series about the axis (docs Eq. 8): the derivatives of
    f(z) = s^(-3/2), s = a^2 + z^2, with H0 = (N a^2 / 2) f."""
    c0 = 0.5 * n * a2
    inv = 1.0 / s
    f0 = inv**1.5
    f1 = -3.0 * z * f0 * inv
    f2 = (12.0 * z2 - 3.0 * a2) * f0 * inv * inv
    f3 = 15.0 * z * (3.0 * a2 - 4.0 * z2) * f0 * inv**3
    f4 = 45.0 * (a2 * a2 - 12.0 * a2 * z2 + 8.0 * z2 * z2) * f0 * inv**4
    hz: FloatArray = c0 * (f0 - rho2 / 4.0 * f2 + rho2 * rho2 / 64.0 * f4)
    hr: FloatArray = c0 * (-0.5 * f1 + rho2 / 16.0 * f3)
    return hz, hr


def loop_field(
    points: FloatArray, centre: FloatArray, axis: FloatArray, radius: float, turns: float
) -> FloatArray:
    """H [A/m per A], shape (n, 3), of one loop (centre [m], unit `axis`, `radius` [m],
    `turns`) at `points` (n, 3) [m], in the points' frame (docs Eqs. 6-8). Positive current
    circulates right-handed about `axis`: the field at the centre points along it."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    nrm = np.asarray(axis, dtype=np.float64)
    d = pts - np.asarray(centre, dtype=np.float64)
    z = d @ nrm
    rvec = d - z[:, None] * nrm
    rho = np.sqrt(np.einsum("ij,ij->i", rvec, rvec))
    hz, hr = loop_field_local(rho, z, radius, turns)
    out: FloatArray = hz[:, None] * nrm + hr[:, None] * rvec
    return out


def coil_fields(
    points: FloatArray,
    centres: FloatArray,
    axes: FloatArray,
    radii: FloatArray,
    turns: FloatArray,
) -> FloatArray:
    """H [A/m per A] of every coil at every point: shape (coils, points, 3), for coils
    given by `centres` (c, 3) [m], unit `axes` (c, 3), `radii` (c,) [m] and `turns` (c,),
    and `points` (p, 3) [m] (docs Eqs. 6-8; one vectorised evaluation)."""
    pts = np.asarray(points, dtype=np.float64)
    # Component by component: einsum's set-up costs more than the arithmetic at 10 x 2.
    dx = pts[None, :, 0] - centres[:, 0:1]
    dy = pts[None, :, 1] - centres[:, 1:2]
    dz = pts[None, :, 2] - centres[:, 2:3]
    nx, ny, nz = axes[:, 0:1], axes[:, 1:2], axes[:, 2:3]
    z = dx * nx + dy * ny + dz * nz
    rx, ry, rz = dx - z * nx, dy - z * ny, dz - z * nz
    rho = np.sqrt(rx * rx + ry * ry + rz * rz)
    hz, hr = loop_field_local(rho, z, radii[:, None], turns[:, None])
    out: FloatArray = np.stack([hz * nx + hr * rx, hz * ny + hr * ry, hz * nz + hr * rz], axis=2)
    return out
