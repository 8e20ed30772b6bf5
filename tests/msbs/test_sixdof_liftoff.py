"""Lift-off from the support to hover in every axis, then the 0.098 N x step (msbs.sixdof
support and simulator, `msbs sim --dof 6 --scenario liftoff`; docs/model-6dof.md Section 18).
"""

from __future__ import annotations

import numpy as np
import pytest

from msbs.params import ParamError
from msbs.sixdof.simulator import settings_6dof, simulate_6dof


@pytest.fixture(scope="module")
def rig() -> tuple[object, dict]:
    res = simulate_6dof(settings_6dof("rig", "liftoff"), 4.5)
    return res, res.metrics()


def test_the_rod_rests_then_lifts_to_hover_in_every_axis(rig: tuple[object, dict]) -> None:
    res, m = rig
    lift = m["liftoff"]
    assert res.lost() is None  # type: ignore[attr-defined]
    # It rested on the support (5 mm below hover), the rope slack (no load) until the step.
    assert lift["rest_pose"][2] == pytest.approx(-0.005, abs=3e-5)
    loads = res.loads  # type: ignore[attr-defined]
    t = res.t  # type: ignore[attr-defined]
    assert np.all(loads[t < 3.0] == 0.0) and np.all(loads[t >= 3.0, 0] == 0.098)
    # Contact lost for good before the ramp ends; z within 5 % of the lift in 0.7-0.95 s
    # of the 1 s ramp, no more than 1 % overshoot.
    assert lift["liftoff_s"] is not None and lift["liftoff_s"] < 1.5
    assert 0.6 < lift["rise_time_5pct_s"] < 1.0
    assert lift["overshoot_pct"] < 1.0
    dev = lift["lift_max_dev"]
    assert dev["z_mm"] < 0.05 and dev["y_mm"] < 0.02 and dev["x_mm"] < 0.05
    assert dev["pitch_mrad"] < 0.5 and dev["yaw_mrad"] < 0.5
    # Hover: every axis near its target before the step.
    pose = res.pose  # type: ignore[attr-defined]
    settled = (t > 2.5) & (t < 3.0)
    assert np.abs(pose[settled, 2]).max() < 2e-5
    assert np.abs(pose[settled, 1]).max() < 2e-5
    assert np.abs(pose[settled, 3:]).max() < 5e-4


def test_the_x_step_is_rejected_after_the_lift(rig: tuple[object, dict]) -> None:
    res, m = rig
    lift = m["liftoff"]
    step = lift["step_max_dev"]
    assert 0.3 < step["x_mm"] < 2.0  # the DFCF's swing under the 0.098 N step (0.89 mm)
    assert step["z_mm"] < 0.02 and step["y_mm"] < 0.02
    t, pose = res.t, res.pose  # type: ignore[attr-defined]
    # On its way back: 1.5 s after the step the x deviation is well under its peak and
    # falling (the rig's x integral is slow: 0.50 mm at 4.5 s from the 0.89 mm peak).
    dev = np.abs(pose[:, 0] - 0.156)
    assert dev[-1] < 0.7 * step["x_mm"] * 1e-3 and dev[-1] < dev[t > 3.5][0]
    assert lift["voltage_peak_max_V"] < lift["u_max_V"]
    assert m["held_in_gap"] is True and m["allocation_unmet_fraction"] == 0.0


def test_bad_lift_parameters_are_refused_by_name() -> None:
    with pytest.raises(ParamError, match="lift_time"):
        settings_6dof("rig", "liftoff", "dfcf", {"lift_time": -1.0})
