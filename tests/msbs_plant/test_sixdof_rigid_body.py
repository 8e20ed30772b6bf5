"""The rod as a 6-DOF rigid body with ten RL coils (msbs.sixdof.rigid_body,
docs/model-6dof.md Section 5): energy and angular momentum conserved with no coils and no
damping, energy conserved in the coils' field with the currents held, free fall with g,
hover on the minimum-norm currents, each coil's RL circuit behind its chopper, roll left
free and damped only by its passive damping, the stops, and inputs refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import quat_from_angles, rotation_matrix
from msbs.sixdof.rigid_body import SixDofPlant, inertia

TUMBLE_R = np.array([0.12, 0.001, 0.0])
TUMBLE_Q = quat_from_angles(0.02, -0.01, 0.3)
TUMBLE_V = np.array([0.01, -0.02, 0.05])
TUMBLE_W = np.array([30.0, 2.0, -1.5])  # rad/s: a fast roll with some pitch and yaw


def plant(preset: str = "paper-sim", **over: object) -> SixDofPlant:
    return SixDofPlant(SixDofSettings.from_table(preset, {"x0": 0.12, **over}))


def test_inertia_is_the_solid_cylinder_of_the_rod() -> None:
    # docs Eq. 16: 8.9e-7 and 5.5e-5 kg m^2 for paper-sim (0.071 kg, 0.096 m x 5 mm).
    j = inertia(SixDofSettings.from_table("paper-sim").model)
    assert j[0] == pytest.approx(8.875e-7, rel=1e-12)
    assert j[1] == j[2] == pytest.approx(0.071 * (3 * 0.005**2 + 0.096**2) / 12, rel=1e-12)
    assert j[1] == pytest.approx(5.5e-5, rel=0.01)


def test_no_coils_no_damping_conserves_energy_and_angular_momentum() -> None:
    p = plant(roll_damping=0.0)
    p.reset(TUMBLE_R, TUMBLE_Q, TUMBLE_V, TUMBLE_W)
    e0 = p.energy()
    h0 = rotation_matrix(p.q) @ (p.J * p.w)  # world-frame angular momentum
    for _ in range(100):  # 50 ms, tumbling and falling
        p.step_currents(np.zeros(10))
        assert p.energy() == pytest.approx(e0, rel=1e-10, abs=1e-15)
    assert p.in_gap
    np.testing.assert_allclose(rotation_matrix(p.q) @ (p.J * p.w), h0, rtol=1e-9, atol=1e-15)
    assert np.linalg.norm(p.q) == pytest.approx(1.0, abs=1e-14)


def test_energy_is_conserved_in_the_field_of_held_currents() -> None:
    # Kinetic + gravity + the magnetic potential of docs Eq. 4: conserved only if the
    # force and the torque the dynamics use are the gradients of that potential.
    p = plant(roll_damping=0.0)
    p.reset(TUMBLE_R, TUMBLE_Q, TUMBLE_V, TUMBLE_W)
    weight = np.array([0.0, 0.0, p.m * p.settings.gravity, 0.0, 0.0])
    held = p.model.min_norm_currents(p.r, p.e, weight)
    held += np.random.default_rng(4).normal(size=10) * 3.0
    p.step_currents(held)
    e0 = p.energy()
    em = []
    for _ in range(100):
        p.step_currents(held)
        em.append(p.model.energy(p.r, p.e, p.i))
        assert p.energy() == pytest.approx(e0, abs=1e-9 * abs(e0))
    # The field did work: the magnetic term is no constant.
    assert np.ptp(em) > 1e-4 * abs(e0)


def test_the_rod_falls_with_g_and_rests_on_the_lateral_stop() -> None:
    p = plant()
    for _ in range(100):  # 50 ms: z = -g t^2 / 2, exact for RK4
        p.step(np.zeros(10))
        t = p.t
        np.testing.assert_allclose(p.r, [0.12, 0.0, -0.5 * 9.81 * t * t], atol=1e-15)
        np.testing.assert_allclose(p.v, [0.0, 0.0, -9.81 * t], atol=1e-14)
    assert p.in_gap
    while p.in_gap:
        p.step(np.zeros(10))
    # 20 mm down after sqrt(2 * 0.02 / 9.81) = 63.9 ms: on the stop, at rest, for good.
    assert p.t == pytest.approx(math.sqrt(2 * 0.02 / 9.81), abs=p.dt)
    np.testing.assert_allclose(p.r, [0.12, 0.0, -0.02], atol=1e-12)
    assert not p.v.any() and not p.w.any()
    p.step(np.full(10, 1.0))
    assert not p.in_gap and p.r[2] == pytest.approx(-0.02)
    assert np.all(p.i > 0)  # the coils still respond while the rod rests


def test_gravity_zero_and_at_rest_nothing_moves() -> None:
    p = plant(gravity=0.0)
    for _ in range(10):
        p.step(np.zeros(10))
    np.testing.assert_array_equal(p.r, [0.12, 0.0, 0.0])


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
def test_minimum_norm_currents_hold_the_rod_at_hover(preset: str) -> None:
    s = SixDofSettings.from_table(preset)
    hover = 0.5 * (s.head_coils_x + s.tail_coils_x)
    p = SixDofPlant(s.with_values(x0=hover))
    weight = np.array([0.0, 0.0, p.m * s.gravity, 0.0, 0.0])
    held = p.model.min_norm_currents(p.r, p.e, weight)
    p.step_currents(held)
    # One period on the equilibrium (unstable, as every MSBS is, so only briefly).
    np.testing.assert_allclose(p.r, [hover, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(p.v, 0.0, atol=1e-12)
    np.testing.assert_allclose(p.w, 0.0, atol=1e-9)


def test_each_coil_is_an_rl_circuit() -> None:
    p = plant()
    c = p.coils
    u = np.linspace(-1.0, 1.0, 10)  # small: far from every current limit
    for _ in range(40):
        p.step(u)
    t = p.t
    expected = u / c.resistance * (1 - np.exp(-c.resistance * t / c.inductance))
    np.testing.assert_allclose(p.i, expected, rtol=1e-9)
    assert not p.current_limited.any()


def test_choppers_clamp_the_voltage_and_limits_stop_the_current() -> None:
    p = plant(lateral_i_max=3.0)
    p.reset(np.array([0.12, 0.0, 0.0]))
    p.step(np.full(10, 500.0))
    np.testing.assert_array_equal(p.u, np.full(10, 110.0))
    for _ in range(200):
        p.step(np.full(10, 110.0))
    np.testing.assert_allclose(p.i[1:9], 3.0)  # lateral coils at their own limit
    assert np.all(p.i[[0, 9]] <= 50.0) and p.current_limited[1:9].all()


def test_roll_is_free_and_only_its_passive_damping_slows_it() -> None:
    # No field torques roll, so in a strong field a spinning rod keeps its roll rate
    # with no damping and loses it as exp(-c t / J_xx) with it.
    for c_roll in (0.0, 2e-6):
        p = plant(gravity=0.0, roll_damping=c_roll)
        p.reset(np.array([0.12, 0.0, 0.0]), w=np.array([50.0, 0.0, 0.0]))
        held = np.random.default_rng(1).normal(size=10) * 5.0
        for _ in range(40):
            p.step_currents(held)
        expected = 50.0 * math.exp(-c_roll * p.t / p.J[0])
        assert p.w[0] == pytest.approx(expected, rel=1e-8)


def test_external_force_and_torque_act_in_the_world_frame() -> None:
    p = plant(gravity=0.0)
    p.step(np.zeros(10), f_ext=np.array([-0.1, 0.0, 0.0]), tau_ext=np.array([0.0, 1e-4, 0.0]))
    assert p.v[0] == pytest.approx(-0.1 / p.m * p.dt, rel=1e-12)
    assert p.w[1] == pytest.approx(1e-4 / p.J[1] * p.dt, rel=1e-6)
    assert p.pitch_yaw[0] > 0  # a torque about +y lowers the head: positive pitch


def test_leaving_the_gap_along_x_rests_on_its_end() -> None:
    p = plant(gravity=0.0)
    p.reset(np.array([0.2395, 0.0, 0.0]), v=np.array([1.0, 0.0, 0.0]))
    p.step(np.zeros(10))
    assert not p.in_gap
    np.testing.assert_allclose(p.r, [0.24, 0.0, 0.0])


def test_bad_inputs_are_refused_by_name() -> None:
    p = plant()
    with pytest.raises(ValueError, match="coil voltages must be 10 values"):
        p.step(np.zeros(9))
    with pytest.raises(ValueError, match="coil currents must be finite"):
        p.step_currents(np.full(10, math.nan))
    with pytest.raises(ValueError, match="external force must be 3 values"):
        p.step(np.zeros(10), f_ext=np.zeros(2))
