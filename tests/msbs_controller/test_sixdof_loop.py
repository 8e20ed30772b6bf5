"""The pieces of the offline 6-DOF loop (docs/model-6dof.md Sections 9-12): the K table
against the exact model, the loop's plant against the stage-1 RK4 plant, the x axis as the
one-axis DFCF inside the whole, the x estimate from K's full first row, and the safe output
on an invalid sample."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.control.dfcf import STATUS_INVALID_INPUT, ControllerSettings, DfcfController
from msbs.estimation.estimators import EstimatorSettings
from msbs.params import PRESETS
from msbs.plant.force import ForceLaw
from msbs.sixdof.coils import coil_set
from msbs.sixdof.controller import SixDofController, SixDofControllerSettings
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import axis_from_angles, quat_from_angles, rotation_matrix
from msbs.sixdof.rigid_body import SixDofPlant
from msbs.sixdof.simulator import settings_6dof
from msbs.sixdof.table import WrenchTable, WrenchTableSettings, hover_pose
from msbs.sixdof.wrench import WrenchModel, volume_poses

HOVER = [0.12, 0.0, 0.0, 0.0, 0.0]


def values(**over: object) -> dict[str, object]:
    return settings_6dof("paper-sim", "hover", "dfcf", over)


def hover_currents(ctl: SixDofController) -> list[float]:
    w = np.array([0.0, 0.0, 0.071 * 9.81, 0.0, 0.0])
    out: list[float] = ctl.allocator.solve(ctl.table.reduced(HOVER), w, np.zeros(10)).currents
    return list(out)


@pytest.mark.parametrize("preset", PRESETS)
def test_the_table_is_the_exact_k_to_second_order(preset: str) -> None:
    s = SixDofSettings.from_table(preset)
    wm = WrenchModel(coil_set(s), s.model)
    tab = WrenchTable(wm, hover_pose(s), WrenchTableSettings.from_table(preset))
    rng = np.random.default_rng(7)
    worst = 0.0
    for r, e in volume_poses(s, 3)[::3]:  # 81 poses over the working volume, jittered
        pose = [*r.tolist(), math.asin(-e[2]), math.atan2(e[1], e[0])]
        pose = [p + dp for p, dp in zip(pose, rng.uniform(-1, 1, 5) * 1e-4, strict=True)]
        axis = axis_from_angles(pose[3], pose[4])
        exact = wm.matrix(np.array(pose[:3]), axis), wm.reduced(np.array(pose[:3]), axis)
        for got, want in zip((tab.matrix(pose), tab.reduced(pose)), exact, strict=True):
            worst = max(worst, float((np.abs(got - want).max(0) / np.abs(want).max(0)).max()))
    assert worst < 1e-4  # docs Eq. 21: ~4e-5 at the default steps
    assert 1.5 < tab.condition_max < 2.7 and tab.nodes > 10
    node = tab.node(HOVER)  # exact at a node
    np.testing.assert_allclose(
        tab.matrix(list(node.pose)), wm.matrix(np.array(node.pose[:3]), np.eye(3)[0]), atol=1e-16
    )


def test_the_loop_plant_follows_the_rk4_plant() -> None:
    s = SixDofSettings.from_table("paper-sim", {"x0": 0.12})
    rk4, fast = SixDofPlant(s), LoopPlant(s)
    r0 = np.array([0.1205, 4e-4, -3e-4])
    q0 = quat_from_angles(0.004, -0.003, 0.2)
    v0 = np.array([0.001, -0.002, 0.003])
    w0 = np.array([0.5, 0.02, -0.05])
    ctl = SixDofController(SixDofControllerSettings.from_values(values()))
    hover = np.array(hover_currents(ctl))
    for p in (rk4, fast):
        p.reset(r0, q0, v0, w0)
        p.i = hover
    rng = np.random.default_rng(3)
    u = hover * rk4.coils.resistance + rng.normal(size=(200, 10)) * 0.3
    for k in range(200):  # 0.1 s open loop: the rod drifts 3 mm and turns 60 mrad
        rk4.step(u[k], np.array([-0.05, 0.01, 0.0]), np.array([0.0, 1e-4, 0.0]))
        fast.step(u[k], np.array([-0.05, 0.01, 0.0]), np.array([0.0, 1e-4, 0.0]))
    assert np.abs(rk4.r - r0).max() > 3e-3
    # Within 5e-5 of the motion: the table's K (~4e-5 of K) is what separates them.
    np.testing.assert_allclose(fast.r, rk4.r, atol=1.5e-7)
    np.testing.assert_allclose(fast.v, rk4.v, atol=3e-6)
    np.testing.assert_allclose(fast.e, rk4.e, atol=1e-5)
    np.testing.assert_allclose(fast.w, rk4.w, atol=1.5e-4)
    np.testing.assert_allclose(fast.i, rk4.i, atol=1e-10)  # the RL response, exact


def test_the_loop_plant_conserves_angular_momentum_and_falls_with_g() -> None:
    s = SixDofSettings.from_table("paper-sim", {"x0": 0.12, "roll_damping": 0.0})
    p = LoopPlant(s)
    p.reset(
        np.array([0.12, 0.0, 0.0]),
        quat_from_angles(0.02, -0.01, 0.3),
        None,
        np.array([30.0, 2.0, -1.5]),
    )
    h0 = rotation_matrix(p.q) @ (p.J * p.w)
    for _ in range(60):  # 30 ms without current: a free tumble and fall
        p.step(np.zeros(10))
    np.testing.assert_allclose(rotation_matrix(p.q) @ (p.J * p.w), h0, rtol=1e-12, atol=1e-18)
    t = 60 * s.control_period
    assert p.r[2] == pytest.approx(-0.5 * 9.81 * t * t, rel=1e-12)
    # A coil driven past its limit rests there (the chopper's limit, as SixDofPlant).
    p2 = LoopPlant(s)
    p2.step(np.full(10, 110.0))
    for _ in range(400):
        p2.step(np.full(10, 110.0))
    assert p2.i.max() == pytest.approx(50.0, abs=1e-9)


def test_the_x_axis_is_the_one_axis_dfcf_inside_the_whole() -> None:
    v = values()
    ctl = SixDofController(SixDofControllerSettings.from_values(v))
    one = DfcfController(ControllerSettings.from_values(v))
    cur = hover_currents(ctl)
    cur[0] = cur[9] = 1.7
    for k in range(20):
        x = 0.1215 + 1e-4 * k
        got = ctl.update([x, 0.0, 0.0, 0.0, 0.0], cur, [0.05, 0.0, 0.0, 0.0, 0.0])
        want = one.update(x, 1.7, 0.05)
        # The pair's reference is the one-axis loop's current, its voltage-mode compensation
        # passed through the current loop (i_ref + u_c / k_c), to the 0.2 % of F_x the
        # lateral coils carry; its two coils split it by their own columns of K.
        i_one = want.current_reference + want.compensation / 4.5
        mean = 0.5 * (got.current_refs[0] + got.current_refs[9])
        assert mean == pytest.approx(i_one, rel=3e-3)
        # So the pair's voltage is the one-axis pair's, to k_c times that, and each coil's
        # current loop is the one-axis loop's: u = k_c (I* - I) + r_hat I.
        assert 0.5 * (got.voltages[0] + got.voltages[9]) == pytest.approx(
            want.voltage, abs=4.5 * 3e-3 * abs(i_one)
        )
        for c in (0, 9):
            u = 4.5 * (got.current_refs[c] - 1.7) + 0.5 * 1.7
            assert got.voltages[c] == pytest.approx(u, rel=1e-12)


def test_the_x_estimate_takes_the_lateral_coils_push() -> None:
    # The rod held still at hover with coils 1 and 3 pushing it along +x and the x pair
    # cancelling that: no load acts. The full first row of K sees none; g(x) I alone
    # (the one-axis estimator's force) would take the lateral push for a 20 mN load.
    v = values()
    cs = SixDofControllerSettings.from_values(v)
    ctl = SixDofController(cs)
    est = SixDofEstimator(EstimatorSettings.from_values(v), cs.model, ctl.table, (0,))
    k5 = ctl.table.reduced(HOVER)
    cur = np.array(hover_currents(ctl))
    cur[[1, 3]] += 2.0
    push = float(k5[0] @ cur)
    cur[[0, 9]] = -push / (k5[0, 0] + k5[0, 9])
    assert abs(float(k5[0] @ cur)) < 1e-15
    for _ in range(2000):  # 1 s: the TD's 5 Hz filter has settled
        f = est.update(HOVER, cur.tolist())[0]
    assert abs(f) < 1e-9
    g_only = ForceLaw(cs.model.model).gain(0.12) * cur[0]
    assert abs(g_only) == pytest.approx(0.02, rel=0.05)


def test_an_invalid_sample_gives_the_safe_output_and_freezes_the_loops() -> None:
    ctl = SixDofController(SixDofControllerSettings.from_values(values()))
    cur = hover_currents(ctl)
    for _ in range(5):
        ctl.update([0.1205, 1e-4, 0.0, 0.0, 0.0], cur)
    state = [(lp.integral, lp.y_prev) for lp in ctl.loops], ctl.x.loop.integral
    cmd = ctl.update([0.1205, math.nan, 0.0, 0.0, 0.0], cur, pose_valid=[True, False] + [True] * 3)
    assert cmd.safe_output and cmd.status == STATUS_INVALID_INPUT
    assert cmd.voltages == [0.0] * 10
    assert ([(lp.integral, lp.y_prev) for lp in ctl.loops], ctl.x.loop.integral) == state
    assert ctl.counts["safe_outputs"] == 1
    cmd = ctl.update([0.1205, 1e-4, 0.0, 0.0, 0.0], cur, currents_valid=True)
    assert not cmd.safe_output and any(u != 0.0 for u in cmd.voltages)
    # Outside the gap and e-stopped: the safe output too.
    assert ctl.update([0.3, 0.0, 0.0, 0.0, 0.0], cur).safe_output
    ctl.estop()
    assert ctl.update(HOVER, cur).safe_output
    ctl.rearm()
    assert not ctl.update(HOVER, cur).safe_output


def test_an_estimate_no_coil_can_answer_is_refused_on_its_axis_alone() -> None:
    # estimate_axes=all: each lateral estimate enters its axis's demand with estimate_gain.
    ctl = SixDofController(SixDofControllerSettings.from_values(values(estimate_axes="all")))
    twin = SixDofController(SixDofControllerSettings.from_values(values(estimate_axes="all")))
    cur = hover_currents(ctl)
    pose = [0.1205, 1e-4, 0.0, 0.0, 0.0]
    bound = ctl.comp_bound
    assert 1.0 < bound[1] < 20.0 and 0.05 < bound[3] < 2.0  # N on y, N m on pitch
    # A plausible 10 mN load on y is followed; a meganewton, and a NaN on pitch, are not:
    # that cycle runs the axis on its PID alone (its twin fed 0 there), the others as fed.
    for est, twin_est in (
        ([0.0, 0.01, 0.0, 0.0, 0.0], [0.0, 0.01, 0.0, 0.0, 0.0]),
        ([0.0, 1e6, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]),
        ([0.0, 0.01, 0.0, math.nan, 0.0], [0.0, 0.01, 0.0, 0.0, 0.0]),
    ):
        got = ctl.update(pose, cur, est)
        want = twin.update(pose, cur, twin_est)
        assert got.voltages == want.voltages and got.compensation == want.compensation
    assert ctl.counts["compensation_refusals"] == 2 and twin.counts["compensation_refusals"] == 0
    assert ctl.refusal == "non-finite pitch estimate nan: no compensation", ctl.refusal
    ctl.update(pose, cur, [0.0, 0.0, -2.0 * bound[2] / 0.5, 0.0, 0.0])
    assert ctl.refusal.startswith("z compensation -") and "authority on z" in ctl.refusal


def test_the_x_refusals_are_counted_and_named_by_the_whole() -> None:
    ctl = SixDofController(SixDofControllerSettings.from_values(values()))
    cur = hover_currents(ctl)
    ctl.update([0.1205, 0.0, 0.0, 0.0, 0.0], cur, [1e6, 0.0, 0.0, 0.0, 0.0])
    assert ctl.counts["compensation_refusals"] == 1
    assert ctl.refusal.startswith("compensation ") and "bound: not applied" in ctl.refusal
    assert ctl.update([0.3, 0.0, 0.0, 0.0, 0.0], cur).safe_output
    assert ctl.counts["out_of_range_positions"] == 1
    assert ctl.refusal.startswith("position 0.3 m outside the gap"), ctl.refusal
