"""The wrench of the ten coils on the rod (msbs.sixdof.wrench, docs/model-6dof.md
Sections 1, 4 and 6): the x-axis force law of today at the aligned pose, every force and
torque the gradient of the field energy, no roll torque ever, and the layout's K
conditioned and strong enough over the working volume for both presets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.params import PRESETS, ParamError
from msbs.plant.force import ForceLaw
from msbs.sixdof.coils import coil_set
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import angles_from_axis, axis_from_angles, rod_frame
from msbs.sixdof.wrench import (
    WrenchModel,
    check_layout,
    layout_report,
    pole_strength,
    volume_poses,
)

EX = np.array([1.0, 0.0, 0.0])


def model(preset: str, **over: object) -> tuple[SixDofSettings, WrenchModel]:
    s = SixDofSettings.from_table(preset, over)
    return s, WrenchModel(coil_set(s), s.model)


def rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: `v` turned by `angle` about unit `axis`."""
    return (
        v * math.cos(angle)
        + np.cross(axis, v) * math.sin(angle)
        + axis * (axis @ v) * (1 - math.cos(angle))
    )


def test_pole_strength_is_the_force_laws_c1() -> None:
    # q_m N a2^2 / 2 is Eq. 9's C1: the same rod as msbs.plant.force, not a second one.
    for preset in PRESETS:
        s, wm = model(preset)
        law = ForceLaw(s.model)
        c1 = wm.q_m * s.model.turns * s.model.coil_radius**2 / 2
        assert c1 == pytest.approx(law.c1, rel=1e-14)
    assert pole_strength(SixDofSettings.from_table("paper-sim").model) == pytest.approx(
        9.44e-5, rel=1e-3
    )


@pytest.mark.parametrize("preset", PRESETS)
def test_coils_0_and_9_give_the_x_axis_force_law_over_the_whole_gap(preset: str) -> None:
    s, wm = model(preset)
    law = ForceLaw(s.model)
    d = s.model.coil_distance
    worst = 0.0
    for x in np.linspace(0.0, d, 401)[1:-1]:
        k = wm.matrix(np.array([x, 0.0, 0.0]), EX)
        expected = (law.coil(x), -law.coil(x - d), law.gain(x))
        got = (k[0, 0], k[0, 9], k[0, 0] + k[0, 9])
        for g_k, e_k in zip(got, expected, strict=True):
            worst = max(worst, abs(g_k - e_k) / abs(law.gain(x)))
        # On the axis the x coils push along x only, with no torque.
        np.testing.assert_allclose(k[1:, [0, 9]], 0.0, atol=1e-12 * abs(law.gain(x)))
    print(f"\n{preset}: coils 0, 9 vs the x-axis force law over the gap, worst {worst:.1e}")
    assert worst < 0.01  # the bound; the two agree to round-off
    assert worst < 1e-10


def _poses() -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(11)
    out = [(np.array([0.12, 0.0, 0.0]), EX)]
    for _ in range(4):
        r = np.array([0.12, 0.0, 0.0]) + rng.uniform(-1, 1, 3) * [0.02, 0.008, 0.008]
        out.append((r, axis_from_angles(*rng.uniform(-0.15, 0.15, 2))))
    return out


@pytest.mark.parametrize("pose", range(5))
def test_force_and_torque_are_the_gradients_of_the_field_energy(pose: int) -> None:
    # U = -q_m int e . H ds (docs Eq. 4) by quadrature, independently of the pole formulas:
    # F = -dU/dr and tau . u = -dU/d(angle about u), coil by coil, by central differences.
    _, wm = model("paper-sim")
    r, e = _poses()[pose]
    k = wm.matrix(r, e)
    step = 1e-6
    worst = 0.0
    for c in range(10):
        cur = np.zeros(10)
        cur[c] = 1.0
        fd = np.empty(6)
        for j in range(3):
            dr = np.zeros(3)
            dr[j] = step
            fd[j] = -(wm.energy(r + dr, e, cur) - wm.energy(r - dr, e, cur)) / (2 * step)
            u = np.eye(3)[j]
            up, um = rotate(e, u, step), rotate(e, u, -step)
            fd[3 + j] = -(wm.energy(r, up, cur) - wm.energy(r, um, cur)) / (2 * step)
        scale = np.abs(k[:, c]).max()
        worst = max(worst, float(np.abs(fd - k[:, c]).max() / scale))
    print(f"\npose {pose}: K vs finite differences of the energy, worst {worst:.1e} of a column")
    assert worst < 1e-6


def test_no_field_ever_rolls_the_rod() -> None:
    _, wm = model("rig")
    rng = np.random.default_rng(2)
    for r, e in _poses():
        k = wm.matrix(r, e)
        torque = k[3:] @ rng.normal(size=10) * 50
        assert abs(torque @ e) < 1e-14 * max(1e-12, np.linalg.norm(torque))
        # Rolling the rod about its own axis leaves the energy and the force unchanged.
        cur = rng.normal(size=10)
        assert wm.energy(r, rotate(e, e, 0.7), cur) == pytest.approx(wm.energy(r, e, cur))


def test_reduced_k_holds_the_force_and_the_two_torques_about_the_rod_frame() -> None:
    _, wm = model("paper-sim")
    r, e = _poses()[2]
    k, k5 = wm.matrix(r, e), wm.reduced(r, e)
    p, y = rod_frame(e)
    np.testing.assert_allclose(k5[:3], k[:3])
    # The torque is in the plane of p and y' (nothing along e), so K5 loses nothing.
    np.testing.assert_allclose(np.outer(p, k5[3]) + np.outer(y, k5[4]), k[3:], atol=1e-15)
    np.testing.assert_allclose(wm.scaled(r, e)[3:], k5[3:] / wm.half)


@pytest.mark.parametrize("preset", PRESETS)
def test_layout_is_well_conditioned_and_strong_over_the_working_volume(preset: str) -> None:
    s, wm = model(preset)
    rep = layout_report(s)
    auth = rep.authority
    print(
        f"\n{preset}: cond(K5 scaled) over {len(volume_poses(s))} poses of the working volume "
        f"{rep.condition_min:.2f}-{rep.condition_max:.2f}, at hover {rep.condition_hover:.2f}; "
        f"hover currents max {rep.hover_current_max:.2f} A for {rep.weight:.3f} N; authority "
        f"F {auth[0]:.2f}/{auth[1]:.2f}/{auth[2]:.2f} N, tau {auth[3]:.3f}/{auth[4]:.3f} N m"
    )
    assert 1.0 <= rep.condition_min <= rep.condition_hover <= rep.condition_max < 3.0
    assert check_layout(s).condition_max == rep.condition_max
    # Holding the weight takes a tenth of the lateral limit, on the four z coils only.
    assert rep.hover_current_max < 0.15 * s.lateral_i_max
    z_coils = [1, 3, 5, 7]
    others = [c for c in range(10) if c not in z_coils]
    np.testing.assert_allclose(rep.hover_currents[others], 0.0, atol=1e-9)
    hover = np.array([0.5 * (s.head_coils_x + s.tail_coils_x), 0.0, 0.0])
    w = wm.reduced(hover, EX) @ rep.hover_currents
    np.testing.assert_allclose(w, [0.0, 0.0, rep.weight, 0.0, 0.0], atol=1e-12)
    # Every axis with margin: several times the weight on x, y and z, and torques far
    # beyond the weight times the rod's half-length.
    assert np.all(auth[:3] > 3 * rep.weight)
    assert np.all(auth[3:] > 3 * rep.weight * s.model.rod_length / 2)


def test_a_layout_that_cannot_push_an_axis_is_refused() -> None:
    # Both lateral stations at the rod's centre: the lateral coils give torque but no
    # lateral force, so F_y and F_z cannot be commanded (cond(K) is unbounded).
    s = SixDofSettings.from_table("paper-sim", {"head_coils_x": 0.12, "tail_coils_x": 0.12})
    with pytest.raises(ParamError, match=r"cond\(K\) reaches .* condition_max=10"):
        check_layout(s)


def test_a_layout_that_cannot_hold_the_weight_is_refused() -> None:
    s = SixDofSettings.from_table("paper-sim", {"lateral_i_max": 2.0})
    with pytest.raises(
        ParamError, match=r"weight 0.697 N takes .* A in coil 1, beyond its limit 2 A"
    ):
        check_layout(s)


def test_volume_poses_cover_the_box_and_refuse_a_one_point_grid() -> None:
    s = SixDofSettings.from_table("rig")
    poses = volume_poses(s, 2)
    assert len(poses) == 32
    xs = {round(float(r[0]), 9) for r, _ in poses}
    assert xs == {round(0.156 - 0.01, 9), round(0.156 + 0.01, 9)}
    with pytest.raises(ValueError, match="at least 2"):
        volume_poses(s, 1)


def test_pose_jacobian_predicts_the_wrench_of_a_small_displacement() -> None:
    _, wm = model("paper-sim")
    r, e = _poses()[3]
    cur = np.random.default_rng(8).normal(size=10) * 5
    jac = wm.pose_jacobian(r, e, cur)
    pitch, yaw = angles_from_axis(e)
    base = wm.reduced(r, e) @ cur

    def remainder(d: np.ndarray) -> tuple[float, float]:
        moved = wm.reduced(r + d[:3], axis_from_angles(pitch + d[3], yaw + d[4])) @ cur
        return float(np.abs(moved - base - jac @ d).max()), float(np.abs(moved - base).max())

    for d in (np.array([2e-4, -1e-4, 1e-4, 2e-3, -1e-3]), np.array([0, 0, 3e-4, 0, 0])):
        left, change = remainder(d)
        half, _ = remainder(d / 2)
        # What the Jacobian leaves is second order: a few % here, a quarter at half the step.
        assert left < 0.03 * change
        assert 3.0 < left / half < 5.0
