"""The 6-DOF balance core (msbs.sixdof.balance): a known wrench on every axis recovered
from the offline loop's pose and currents within the accuracy table's bounds, the weight
read as lift on a rod at rest with no current, no roll torque published, lost samples
bridged and long gaps withheld, and bad parameters refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.analysis import sixdof_balance_accuracy as acc
from msbs.params import ParamError
from msbs.sixdof import balance
from msbs.sixdof.rigid_body import inertia
from msbs.sixdof.simulator import settings_6dof, simulate_6dof
from msbs.sixdof.table import hover_pose

# A step on every axis at once from 0.6 s (f_d, F_y, F_z [N], M_pitch, M_yaw [N m]).
LOADS = (0.1, 0.05, -0.05, 0.001, -0.001)
OVER = {
    "disturbance": "step",
    "disturbance_amplitude": LOADS[0],
    "disturbance_start": 0.6,
    **{f"load_{a}": "step" for a in ("y", "z", "pitch", "yaw")},
    **{
        f"load_{a}_amplitude": v for a, v in zip(("y", "z", "pitch", "yaw"), LOADS[1:], strict=True)
    },
}


@pytest.fixture(scope="module")
def run() -> tuple[dict[str, object], object]:
    values = settings_6dof("paper-sim", "square", "dfcf", OVER)
    res = simulate_6dof(values, 2.0, check=False)
    assert res.held_in_gap
    return values, res


def _values(**over: object) -> dict[str, object]:
    base = settings_6dof("paper-sim", "square", "dfcf")
    return acc.balance_values(base, over)


def test_a_known_wrench_is_recovered_within_the_tables_bounds(run: tuple) -> None:
    values, res = run
    figures = acc.accuracy(values, res)["axes"]
    # The stated table (docs/balance.md): bias <= 0.2 % of the load; rms error the C1
    # noise through the FIR's second difference (x 6 mN, y and z 15-16 mN, moments
    # 0.11 mN m); settled at the first reading after the step.
    noise = {"x": 0.0065, "y": 0.017, "z": 0.017, "pitch": 1.25e-4, "yaw": 1.25e-4}
    for name, amp in zip(balance.NAMED_AXES, LOADS, strict=True):
        f = figures[name]
        assert f["load"] == "step" and f["amplitude"] == pytest.approx(abs(amp))
        assert abs(f["bias"]) < 0.002 * abs(amp), (name, f)
        assert f["rms"] < noise[name], (name, f)
        assert f["settling_ms"] is not None and f["settling_ms"] < 10.0, (name, f)


def test_without_sensor_noise_the_wrench_is_the_load(run: tuple) -> None:
    values, res = run
    p = acc.balance_values(values)
    bal, outs = balance.run(p, res.pose, res.currents)
    good = [o for o in outs if o.valid and o.t_ref > 1.2]  # the steps settled
    assert len(good) > 100 and bal.withheld == 0
    named = np.array([o.named for o in good])
    idx = np.rint(np.array([o.t_ref for o in good]) / bal.dt).astype(int)
    err = np.abs(named - res.loads[idx]).max(axis=0)
    # Within 0.1 % of each load (measured: 4e-5 N, 2.7e-7 N m at most).
    assert np.all(err < 1e-3 * np.abs(LOADS)), err
    # The published torque has no roll component (not measured): zero along the axis (the
    # axis through the FIR, within its ~1e-6 rad of the true axis at the stamp).
    along = [float(np.dot(o.torque, _axis_of(res.pose[i]))) for o, i in zip(good, idx, strict=True)]
    assert max(abs(a) for a in along) < 1e-5 * abs(LOADS[3])


def _axis_of(pose: np.ndarray) -> np.ndarray:
    p, y = float(pose[3]), float(pose[4])
    return np.array([math.cos(y) * math.cos(p), math.sin(y) * math.cos(p), -math.sin(p)])


def test_a_rod_at_rest_without_current_reads_its_weight_as_lift() -> None:
    p = _values()
    bal = balance.SixDofBalance(p)
    pose = hover_pose(balance.SixDofSettings.from_values(p)).tolist()
    outs = []
    for k in range(600):
        outs += bal.push(k, pose, [True] * 5, [0.0] * 10, True)
    assert outs and all(o.valid for o in outs)
    m = bal.mass
    assert m == pytest.approx(0.071)
    last = outs[-1]
    assert last.force == pytest.approx((0.0, 0.0, m * 9.81), abs=1e-12)
    assert last.named[:3] == pytest.approx((0.0, 0.0, m * 9.81), abs=1e-12)
    assert last.torque == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    j = inertia(balance.SixDofSettings.from_values(p).model)
    assert bal.j_transverse == float(j[1]) and bal.j_axial == float(j[0])
    # The readings' instants: every 10th sample once the span is full, the FIR's delay.
    assert bal.delay_s * 1e3 == pytest.approx(91.5)
    assert last.t_ref == pytest.approx((last.sample - bal.delay_samples) * bal.dt)


def test_lost_samples_are_bridged_and_a_long_gap_withheld() -> None:
    p = _values()
    pose = hover_pose(balance.SixDofSettings.from_values(p)).tolist()
    bal = balance.SixDofBalance(p)
    for k in range(3000):
        if 1000 <= k < 1005 or 2000 <= k < 2100:  # 2.5 ms lost, then 50 ms lost
            continue
        bal.push(k, pose, [True] * 5, [0.0] * 10, True)
    instants = sum(1 for k in range(bal.n - 1, 3000) if k % 10 == 0)
    assert bal.gap_samples == 105 and bal.long_gaps == 1
    assert bal.outputs + bal.withheld == instants
    # The 50 ms gap withholds the readings whose span holds it (gap + span, 10 apart).
    assert bal.withheld == pytest.approx((100 + bal.n) / 10, abs=2)
    # An invalid C1 axis is no measurement: a run of them past max_bridge is bad.
    bal2 = balance.SixDofBalance(p)
    for k in range(1000):
        bal2.push(k, pose, [k < 500, True, True, True, True], [0.0] * 10, True)
    assert bal2.bad_samples == 500 and bal2.long_gaps == 1 and bal2.withheld > 0


@pytest.mark.parametrize(
    ("over", "says"),
    [
        ({"output_rate": 300.0}, "output_rate=300 Hz must divide"),
        ({"bandwidth": 150.0}, "bandwidth=150 Hz must lie below"),
        ({"full_scale_moment": -1.0}, "full_scale_moment"),
        ({"assumed_roll_rate": 1e6}, "assumed_roll_rate"),
        ({"table_step_angle": 0.0}, "table_step_angle"),
    ],
)
def test_bad_parameters_are_refused_by_name(over: dict[str, object], says: str) -> None:
    values = {**_values(), **over}
    with pytest.raises(ParamError, match=says):
        balance.SixDofBalance(values)


def test_a_missing_parameter_is_named() -> None:
    values = _values()
    del values["full_scale_moment"]
    with pytest.raises(ParamError, match="needs 'full_scale_moment'"):
        balance.SixDofBalance(values)


def test_an_accelerating_rod_reads_m_a_and_a_turning_one_j_t_alpha() -> None:
    # No current: the load is what accelerates the rod (y = a t^2 / 2, pitch = alpha t^2 / 2),
    # and the FIR's second difference of a quadratic is exact (its taps sum to 1).
    p = _values()
    bal = balance.SixDofBalance(p)
    x0 = hover_pose(balance.SixDofSettings.from_values(p)).tolist()
    a, alpha = 0.2, 0.5  # m/s^2, rad/s^2
    outs = []
    for k in range(800):
        t = k * bal.dt
        pose = [x0[0], 0.5 * a * t * t, 0.0, 0.5 * alpha * t * t, 0.0]
        outs += bal.push(k, pose, [True] * 5, [0.0] * 10, True)
    last = outs[-1]
    assert last.named[1] == pytest.approx(bal.mass * a, rel=1e-6)
    assert last.named[2] == pytest.approx(bal.mass * 9.81, rel=1e-9)
    assert last.named[3] == pytest.approx(bal.j_transverse * alpha, rel=1e-4)
    assert abs(last.named[4]) < 1e-9 * bal.j_transverse * alpha + 1e-15
