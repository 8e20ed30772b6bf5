"""The offline 6-DOF loop (msbs.sixdof.simulator, docs/model-6dof.md Section 13): the rod
held in five axes from a start near the target, the paper-sim square x-load with the x
swing of the one-axis loop, a y step and a pitching-moment step rejected, the metrics, and
runs that repeat sample for sample."""

from __future__ import annotations

import numpy as np
import pytest

from msbs.loop.simulator import settings, simulate
from msbs.params import ParamError
from msbs.sixdof.simulator import AXIS_COILS, SixDofResult, settings_6dof, simulate_6dof

AXES = ("x", "y", "z", "pitch", "yaw")


def run(
    scenario: str, duration: float = 4.0, preset: str = "paper-sim", **over: object
) -> SixDofResult:
    return simulate_6dof(settings_6dof(preset, scenario, "dfcf", over), duration)


def test_hover_holds_every_axis_and_reports_them() -> None:
    res = run("hover", 3.0)
    m = res.metrics()
    assert m["held_in_gap"] and m["small_signal_stable"]
    assert m["safe_outputs"] == 0 and m["allocation_unmet_fraction"] == 0.0
    axes = m["axes"]
    assert set(axes) == set(AXES)  # roll is free, not an entry
    for name in AXES:
        e = axes[name]
        unit = "mm" if name in ("x", "y", "z") else "mrad"
        assert set(e) == {
            f"swing_{unit}",
            f"max_dev_{unit}",
            f"rms_dev_{unit}",
            "held_in_gap",
            "coil",
            "voltage_rms_V",
            "saturated_fraction",
        }
        assert e["held_in_gap"] and e["saturated_fraction"] == 0.0
        assert e["coil"] in AXIS_COILS[name]
    # From 1 mm, 1 mm, 10 mrad and 10 mrad off: y, z within 10 um, the angles within 0.5
    # mrad after the first second (C1's 5 um and 50 urad noise is most of it).
    assert axes["y"]["max_dev_mm"] < 0.01 and axes["z"]["max_dev_mm"] < 0.01
    assert axes["pitch"]["max_dev_mrad"] < 0.5 and axes["yaw"]["max_dev_mrad"] < 0.5
    assert np.abs(res.pose[-400:, 1:3]).max() < 1e-5
    # Today's top-level x keys are there; cond(K) over the run is the layout's (stage 1).
    for key in ("swing_mm", "rms_dev_mm", "voltage_rms_V", "saturated_fraction"):
        assert key in m
    assert 1.9 < m["condition_number_max"] < 2.4
    assert m["roll"]["controlled"] is False
    # The rod starts at rest with no current and lifts its weight within 20 ms.
    assert res.currents[0, [1, 3, 5, 7]].tolist() == [0.0] * 4
    assert abs(res.pose[40, 2] - res.pose[0, 2]) < 2e-4


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
def test_the_square_x_load_swings_x_as_the_one_axis_loop(preset: str) -> None:
    one = simulate(settings(preset, "square", "dfcf"), 4.0).metrics()
    six = run("square", 4.0, preset).metrics()
    assert six["held_in_gap"]
    ratio = six["swing_mm"] / one["swing_mm"]  # type: ignore[operator]
    assert ratio == pytest.approx(1.0, abs=0.1)  # the issue's bound; measured 0.4 %
    assert ratio == pytest.approx(1.0, abs=0.02)
    assert six["axes"]["x"]["swing_mm"] == six["swing_mm"]
    # The other axes barely see it.
    assert six["axes"]["y"]["max_dev_mm"] < 0.01 and six["axes"]["pitch"]["max_dev_mrad"] < 0.5


def test_a_side_force_step_is_rejected() -> None:
    res = run("y-step", 4.0)
    m = res.metrics()
    t = res.t
    y = res.pose[:, 1]
    peak = float(np.abs(y[t > 1.0]).max())
    # 0.05 N on 114 N/m: 0.44 mm without the integrator; it peaks lower and comes back.
    assert 0.2e-3 < peak < 0.44e-3
    assert abs(float(y[-200:].mean())) < 0.1 * peak
    assert m["axes"]["y"]["held_in_gap"] and m["allocation_unmet_fraction"] == 0.0
    assert np.abs(res.pose[t > 1.0, 2]).max() < 1e-5  # z untouched
    assert res.loads[-1].tolist() == [0.0, 0.05, 0.0, 0.0, 0.0]


def test_a_pitching_moment_step_is_rejected() -> None:
    res = run("pitch-step", 4.0)
    t = res.t
    pitch = res.pose[:, 3]
    peak = float(np.abs(pitch[t > 1.0]).max())
    assert 5e-3 < peak < 12e-3  # 1 mN m on 0.088 N m/rad: 11 mrad without the integrator
    assert abs(float(pitch[-200:].mean())) < 0.1 * peak
    assert np.abs(res.pose[t > 1.0, 4]).max() < 5e-4  # yaw untouched


def test_lateral_estimation_halves_the_step_responses() -> None:
    base = run("y-step", 3.0).metrics()["axes"]["y"]["max_dev_mm"]
    est = run("y-step", 3.0, estimate_axes="all", estimate_gain=0.5).metrics()
    assert est["small_signal_stable"]
    assert est["axes"]["y"]["max_dev_mm"] < 0.6 * base  # type: ignore[operator]


def test_runs_repeat_sample_for_sample_and_seeds_matter() -> None:
    a, b = run("square", 1.5), run("square", 1.5)
    for name in ("pose", "measured", "currents", "voltages", "estimates"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = run("square", 1.5, sensor_seed=2)
    assert not np.array_equal(a.measured, c.measured)


def test_dropouts_on_one_axis_give_counted_safe_outputs_and_the_rod_is_held() -> None:
    res = run("hover", 2.0, pose_yaw_dropout=0.01)
    m = res.metrics()
    assert m["held_in_gap"]
    assert 10 < m["safe_outputs"] < 80  # ~1 % of 4000 cycles
    assert np.isnan(res.measured[:, 4]).sum() == m["safe_outputs"]


def test_bad_names_and_durations_are_refused() -> None:
    with pytest.raises(ParamError, match="scenario='liftof'"):
        settings_6dof("paper-sim", "liftof")
    with pytest.raises(ParamError, match="controller='leso'"):
        settings_6dof("paper-sim", "hover", "leso")
    with pytest.raises(ParamError, match="duration"):
        simulate_6dof(settings_6dof(), -1.0)
    with pytest.raises(ParamError, match="lateral_k_p"):
        settings_6dof("paper-sim", "hover", "dfcf", {"lateral_k_p": -1.0})
