"""The coil allocation (msbs.sixdof.allocation, docs/model-6dof.md Section 12):
Eq. 23 gives the demanded wrench with the least weighted current, the x pair carries F_x,
the tabulated pseudo-inverse is Eq. 23 to second order, the current limit and the voltage
headroom hold, and a demand the box cannot meet is met as closely as it can and flagged."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from msbs.sixdof.allocation import REDISTRIBUTED, UNMET, box_least_squares
from msbs.sixdof.controller import SixDofController, SixDofControllerSettings
from msbs.sixdof.pose import axis_from_angles
from msbs.sixdof.simulator import settings_6dof

HOVER = [0.12, 0.0, 0.0, 0.0, 0.0]
WEIGHT = 0.071 * 9.81


def controller(preset: str = "paper-sim", **over: object) -> SixDofController:
    v = settings_6dof(preset, "hover", "dfcf", over)
    return SixDofController(SixDofControllerSettings.from_values(v))


def poses(n: int, seed: int = 1) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    half = np.array([0.01, 0.005, 0.005, 0.05, 0.05])
    return [list(np.array(HOVER) + rng.uniform(-1, 1, 5) * half) for _ in range(n)]


def test_the_demand_is_met_with_the_least_weighted_current() -> None:
    ctl = controller()
    al = ctl.allocator
    rng = np.random.default_rng(2)
    for pose in poses(20):
        k5 = ctl.table.reduced(pose)
        w = np.array([0.3, 0.05, WEIGHT, 1e-3, -1e-3]) * rng.uniform(0.5, 1.5, 5)
        a = al.solve(k5, w, np.zeros(10))
        assert not a.unmet and not a.limited
        np.testing.assert_allclose(k5 @ a.currents, w, atol=1e-12)
        # Least weighted norm: no move in K5's null space lowers sum c_k I_k^2.
        null = np.linalg.svd(k5)[2][5:]
        grad = (a.currents / al.inv_w) @ null.T
        assert np.abs(grad).max() < 1e-9 * np.abs(a.currents / al.inv_w).max()


def test_the_x_pair_carries_the_x_force() -> None:
    ctl = controller()
    k5 = ctl.table.reduced(HOVER)
    a = ctl.allocator.solve(k5, np.array([0.3, 0.0, 0.0, 0.0, 0.0]), np.zeros(10))
    x_part = k5[0, [0, 9]] @ a.currents[[0, 9]]
    assert x_part / 0.3 == pytest.approx(0.998, abs=5e-4)  # allocation_lateral_weight = 100
    assert a.currents[0] == pytest.approx(a.currents[9], rel=1e-9)  # the anti-series pair
    # With equal weights the lateral coils' symmetric pairs take 17 % of F_x.
    even = controller(allocation_lateral_weight=1.0)
    b = even.allocator.solve(k5, np.array([0.3, 0.0, 0.0, 0.0, 0.0]), np.zeros(10))
    assert k5[0, [0, 9]] @ b.currents[[0, 9]] / 0.3 == pytest.approx(0.83, abs=0.01)


def test_the_tabulated_allocation_is_eq_23_to_second_order() -> None:
    ctl = controller()
    scale = np.array([1.0, 1.0, 1.0, 1.0 / 0.048, 1.0 / 0.048])  # torque / (l1/2)
    miss = current = 0.0
    for pose in poses(60, seed=3):
        node, d = ctl.table.locate(pose)
        pp, gx = ctl.alloc_table.entry(node)
        w = np.array([0.2, -0.03, WEIGHT, 5e-4, 2e-4])
        fast = ctl.allocator.fast(pp, w.tolist(), d, [0.0] * 10)
        assert fast is not None
        k5 = ctl.table.reduced(pose)
        exact = ctl.allocator.solve(k5, w, np.zeros(10)).currents
        got = np.array(fast[0])
        miss = max(miss, float(np.abs((k5 @ got - w) * scale).max() / np.abs(w * scale).max()))
        current = max(current, float(np.abs(got - exact).max() / np.abs(exact).max()))
        # The x pair's gain, tabulated, against the table's K5.
        g = gx[0] + sum(dj * gj for dj, gj in zip(d, gx[1:], strict=True))
        assert g == pytest.approx(k5[0, 0] + k5[0, 9], rel=1e-6)
    # The wrench allocated misses the demand by 4e-5 of it (docs Section 12); the currents
    # differ from Eq. 23's more, along K5's null space, which gives no wrench.
    assert miss < 1e-4
    assert current < 2e-3
    # At a node it is Eq. 23 exactly.
    node, d = ctl.table.locate(HOVER)
    pp, _ = ctl.alloc_table.entry(node)
    w = [0.2, -0.03, WEIGHT, 5e-4, 2e-4]
    exact = ctl.allocator.solve(ctl.table.reduced(HOVER), np.array(w), np.zeros(10)).currents
    np.testing.assert_allclose(ctl.allocator.fast(pp, w, d, [0.0] * 10)[0], exact, atol=1e-12)


def test_the_current_limit_and_the_voltage_headroom_hold() -> None:
    ctl = controller()
    al = ctl.allocator
    k5 = ctl.table.reduced(HOVER)
    # 3 N along x: 66 A in the x pair alone, beyond its 50 A and its headroom from rest
    # (k_c = 4.5 V/A: 24 A in one cycle); the lateral coils take the rest, exactly.
    a = al.solve(k5, np.array([3.0, 0.0, WEIGHT, 0.0, 0.0]), np.zeros(10))
    assert a.limited and not a.unmet
    np.testing.assert_allclose(k5 @ a.currents, [3.0, 0.0, WEIGHT, 0.0, 0.0], atol=1e-9)
    lo, hi = al.bounds(np.zeros(10))
    assert np.all(a.currents >= lo - 1e-12) and np.all(a.currents <= hi + 1e-12)
    assert np.abs(a.voltages).max() <= 110.0 + 1e-9
    assert al.counts[REDISTRIBUTED] == 1
    assert hi[0] == pytest.approx(110.0 / 4.5)  # the x coils' headroom from 0 A


def test_a_demand_beyond_the_coils_is_met_as_closely_as_possible_and_flagged() -> None:
    ctl = controller()
    al = ctl.allocator
    k5 = ctl.table.reduced(HOVER)
    w = np.array([0.0, 0.0, 100.0, 0.0, 0.0])  # 14 times the z authority
    a = al.solve(k5, w, np.zeros(10))
    assert a.unmet and al.counts[UNMET] == 1
    lo, hi = al.bounds(np.zeros(10))
    s = al.lever_scale
    best = lsq_linear(k5 * s[:, None], w * s, bounds=(lo, hi), method="bvls")
    miss = np.linalg.norm((k5 @ a.currents - w) * s)
    assert miss <= np.linalg.norm((k5 @ best.x - w) * s) * (1 + 1e-9) + 1e-12
    np.testing.assert_allclose(a.residual, k5 @ a.currents - w, atol=1e-12)
    assert a.achieved[2] == pytest.approx(7.09, abs=0.05)  # docs Section 6: 7.09 N at hover


def test_the_controller_says_when_a_demand_cannot_be_met() -> None:
    # A 10 m offset in the y target's error (through k_p) asks 1000 N: unmet, counted,
    # and the y integrator holds while the demand is cut the way its error pushes.
    ctl = controller()
    hover = ctl.allocator.solve(
        ctl.table.reduced(HOVER), np.array([0.0, 0.0, WEIGHT, 0.0, 0.0]), np.zeros(10)
    ).currents.tolist()
    ctl.update(HOVER, hover)
    far = [0.12, -0.009, 0.0, 0.0, 0.0]  # 9 mm off: 1 N of P alone ...
    ctl.loops[0].k_p = 2e4  # ... times 200: far beyond the coils
    cmd = ctl.update(far, hover)
    assert cmd.unmet and ctl.counts["unmet_demands"] == 1
    held = ctl.loops[0].integral
    ctl.update(far, hover)
    assert ctl.loops[0].integral == held
    assert max(abs(u) for u in cmd.voltages) <= 110.0


def test_box_least_squares_matches_bvls() -> None:
    rng = np.random.default_rng(5)
    for _ in range(100):
        a = rng.normal(size=(5, 10))
        b = rng.normal(size=5) * rng.uniform(0.1, 20)
        lo, hi = -rng.uniform(0.1, 2, 10), rng.uniform(0.1, 2, 10)
        x = box_least_squares(a, b, lo, hi, np.ones(10))
        ref = lsq_linear(a, b, bounds=(lo, hi), method="bvls")
        assert np.all(x >= lo) and np.all(x <= hi)
        assert np.linalg.norm(a @ x - b) <= np.linalg.norm(a @ ref.x - b) + 1e-9


def test_the_layout_pushes_the_x_force_through_the_full_first_row() -> None:
    # Coils 1 and 3 at one current push along +x (stage 1: 0.0051 N/A per coil): the
    # x row of K5, not g(x) of coils 0 and 9 alone, is what an x estimate must use.
    ctl = controller()
    k5 = ctl.table.reduced(HOVER)
    assert k5[0, 1] + k5[0, 3] == pytest.approx(2 * 0.0051, rel=0.05)
    e = axis_from_angles(0.0, 0.0)
    exact = ctl.table.model.reduced(np.array(HOVER[:3]), e)
    np.testing.assert_allclose(k5, exact, atol=1e-15)  # exact at a node
