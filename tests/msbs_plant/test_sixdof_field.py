"""The coil field of the 6-DOF model (msbs.sixdof.field, docs/model-6dof.md Section 3):
on the axis the closed form of paper Eq. 3, off the axis the Biot-Savart integral, across
the near-axis series' threshold continuous, and everywhere a curl- and divergence-free field
(a potential field: what makes the pole model's force the gradient of an energy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.sixdof.field import (
    AXIS_SERIES,
    coil_fields,
    loop_field,
    loop_field_local,
    on_axis_field,
)

CENTRE = np.array([0.1, 0.02, -0.03])
AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
RADIUS, TURNS = 0.05, 120.0


def biot_savart(
    p: np.ndarray, centre: np.ndarray, axis: np.ndarray, a: float, n: float
) -> np.ndarray:
    """H per ampere of an n-turn loop by the Biot-Savart integral, H = n/(4 pi) oint dl x R /
    |R|^3, summed over 4000 equal segments: the trapezoid rule on a smooth periodic integrand
    converges geometrically, to round-off at the distances used here."""
    u = np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    t = np.arange(4000) * 2 * math.pi / 4000
    wire = centre + a * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)
    dl = a * (-np.sin(t)[:, None] * u + np.cos(t)[:, None] * v) * (2 * math.pi / 4000)
    rr = p - wire
    return (
        n
        / (4 * math.pi)
        * np.sum(np.cross(dl, rr) / np.linalg.norm(rr, axis=1)[:, None] ** 3, axis=0)
    )


def test_on_axis_field_is_paper_eq_3() -> None:
    z = np.linspace(-0.3, 0.3, 61)
    expected = TURNS * RADIUS**2 / (2 * (RADIUS**2 + z**2) ** 1.5)
    np.testing.assert_allclose(on_axis_field(z, RADIUS, TURNS), expected, rtol=1e-14)
    pts = CENTRE + z[:, None] * AXIS
    h = loop_field(pts, CENTRE, AXIS, RADIUS, TURNS)
    np.testing.assert_allclose(h @ AXIS, expected, rtol=1e-13)
    # On the axis the field is axial: no radial part.
    np.testing.assert_allclose(h - (h @ AXIS)[:, None] * AXIS, 0.0, atol=1e-12 * expected.max())


def test_off_axis_field_matches_biot_savart() -> None:
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(60):
        p = CENTRE + rng.normal(size=3) * 0.06
        d = p - CENTRE
        z = d @ AXIS
        rho = np.linalg.norm(d - z * AXIS)
        if math.hypot(rho - RADIUS, z) < 0.01:  # not on the winding itself
            continue
        ref = biot_savart(p, CENTRE, AXIS, RADIUS, TURNS)
        got = loop_field(p[None], CENTRE, AXIS, RADIUS, TURNS)[0]
        worst = max(worst, float(np.linalg.norm(got - ref) / np.linalg.norm(ref)))
    print(f"\nloop field vs Biot-Savart, 60 random points: worst relative error {worst:.2e}")
    assert worst < 1e-9


@pytest.mark.parametrize("z", [-0.08, 0.0, 0.03, 0.2])
def test_field_is_continuous_across_the_near_axis_series(z: float) -> None:
    # Just inside and just outside the threshold the series and the elliptic integrals meet,
    # and both agree with Biot-Savart.
    edge = AXIS_SERIES * math.hypot(RADIUS, z)
    rhos = np.array([0.0, 1e-9, edge * (1 - 1e-9), edge * (1 + 1e-9), 10 * edge])
    hz, hr = loop_field_local(rhos, np.full(5, z), RADIUS, TURNS)
    assert abs(hz[2] - hz[3]) <= 1e-12 * abs(hz[2]) + 1e-12
    assert abs(hr[2] - hr[3]) <= 1e-9 * abs(hr[2]) + 1e-9
    u = np.cross(AXIS, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    for rho, hz_k, hr_k in zip(rhos[1:], hz[1:], hr[1:], strict=True):
        p = CENTRE + z * AXIS + rho * u
        ref = biot_savart(p, CENTRE, AXIS, RADIUS, TURNS)
        assert hz_k == pytest.approx(ref @ AXIS, rel=1e-12)
        assert hr_k * rho == pytest.approx(ref @ u, rel=1e-6, abs=1e-12 * abs(hz_k))


def test_field_is_curl_and_divergence_free() -> None:
    rng = np.random.default_rng(5)
    step = 1e-6
    for _ in range(20):
        p = CENTRE + rng.normal(size=3) * 0.05
        jac = np.empty((3, 3))  # jac[i, j] = dH_i / dx_j
        for j in range(3):
            dp = np.zeros(3)
            dp[j] = step
            hp = loop_field(p[None] + dp, CENTRE, AXIS, RADIUS, TURNS)[0]
            hm = loop_field(p[None] - dp, CENTRE, AXIS, RADIUS, TURNS)[0]
            jac[:, j] = (hp - hm) / (2 * step)
        scale = np.abs(jac).max()
        assert abs(np.trace(jac)) < 1e-6 * scale
        np.testing.assert_allclose(jac, jac.T, atol=1e-6 * scale)  # curl H = 0


def test_coil_fields_stacks_each_coil_and_is_linear_in_turns() -> None:
    centres = np.array([CENTRE, [0.0, 0.0, 0.0], [0.2, 0.06, 0.0]])
    axes = np.array([AXIS, [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    radii = np.array([RADIUS, 0.2, 0.03])
    turns = np.array([TURNS, 250.0, 1.0])
    pts = np.array([[0.12, 0.0, 0.0], [0.05, 0.01, -0.02], [0.2, 0.0, 0.001]])
    h = coil_fields(pts, centres, axes, radii, turns)
    assert h.shape == (3, 3, 3)
    for c in range(3):
        one = loop_field(pts, centres[c], axes[c], radii[c], turns[c])
        np.testing.assert_allclose(h[c], one, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(coil_fields(pts, centres, axes, radii, 2 * turns), 2 * h, rtol=1e-15)
