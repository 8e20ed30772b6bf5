"""The 6-DOF loop linearised about hover and its check (msbs.sixdof.stability,
docs/model-6dof.md Section 12): the presets are stable on every axis, the linear model
predicts the loop's own response, and gains or a coil geometry that destabilise an axis are
refused with that axis named."""

from __future__ import annotations

import numpy as np
import pytest

from msbs.estimation.estimators import EstimatorSettings
from msbs.params import PRESETS
from msbs.sixdof.controller import SixDofControllerSettings
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.simulator import settings_6dof
from msbs.sixdof.stability import COIL_GROUP, SixDofClosedLoop, _Loop
from msbs.sixdof.table import WrenchTableSettings


def loop(preset: str = "paper-sim", **over: object) -> SixDofClosedLoop:
    v = settings_6dof(preset, "hover", "dfcf", over)
    return SixDofClosedLoop(
        SixDofSettings.from_values(v),
        EstimatorSettings.from_values(v),
        SixDofControllerSettings.from_values(v),
    )


@pytest.mark.parametrize("preset", PRESETS)
def test_the_presets_hold_every_axis(preset: str) -> None:
    lp = loop(preset)
    assert lp.check() is None
    radii = lp.axis_spectral_radius()
    assert set(radii) == {"x", "y", "z", "pitch", "yaw", COIL_GROUP}
    assert all(r < 1.0 for r in radii.values())
    # The slowest modes are the integrators' (x's is the one-axis loop's 0.99985 on
    # paper-sim), the others are well inside.
    assert radii["x"] == pytest.approx(lp.spectral_radius())
    assert max(radii["y"], radii["z"], radii["pitch"], radii["yaw"]) < 0.998


def test_the_x_axis_is_the_one_axis_loops() -> None:
    from msbs.loop.stability import ClosedLoop

    v = settings_6dof("paper-sim", "hover", "dfcf")
    one = ClosedLoop.from_values(v).spectral_radius()
    assert loop().axis_spectral_radius()["x"] == pytest.approx(one, abs=2e-6)


def test_the_linear_model_predicts_the_loops_response() -> None:
    # A small side force and pitching moment on the loop at rest at the target: the
    # nonlinear step functions against x(k+1) = A x(k) + B w over 0.2 s.
    lp = loop()
    a, b, c = lp.state_space()
    w = np.array([0.0, 2e-3, 0.0, 2e-5, 0.0])
    v = settings_6dof("paper-sim", "hover", "dfcf")
    run = _Loop(
        SixDofSettings.from_values(v),
        EstimatorSettings.from_values(v),
        SixDofControllerSettings.from_values(v),
        WrenchTableSettings.from_values(v),
    )
    for _ in range(3):
        run.step()
    x0 = np.array(run.state())
    y0 = c @ x0
    dx = np.zeros(a.shape[0])
    run.load = list(w)
    worst = np.zeros(5)
    peak = np.zeros(5)
    for _ in range(400):
        run.step()
        dx = a @ dx + b @ w
        got = c @ np.array(run.state()) - y0
        worst = np.maximum(worst, np.abs(got - c @ dx))
        peak = np.maximum(peak, np.abs(got))
    assert peak[1] > 1e-5 and peak[3] > 1e-4  # y and pitch moved (m, rad) ...
    assert worst[1] < 0.01 * peak[1]  # ... as the linear model says
    assert worst[3] < 0.01 * peak[3]


@pytest.mark.parametrize(
    ("over", "axis"),
    [
        ({"k_m": 105.0}, "x"),  # the paper's Fig. 8 divergence, in 6 DOF too
        ({"lateral_k_d": 0.0}, "y"),
        ({"angle_k_p": 2.0}, "pitch"),
        ({"estimate_axes": "all", "estimate_gain": 0.9}, "y"),
    ],
)
def test_gains_that_destabilise_an_axis_are_refused_naming_it(
    over: dict[str, object], axis: str
) -> None:
    lp = loop(**over)
    reason = lp.check()
    assert reason is not None and "unstable" in reason
    radii = lp.axis_spectral_radius()
    assert radii[axis] >= 1.0
    assert axis in reason
    assert lp.spectral_radius() >= 1.0


def test_lateral_estimation_at_half_gain_is_stable() -> None:
    assert loop(estimate_axes="all", estimate_gain=0.5).check() is None


def test_a_geometry_that_cannot_hold_an_axis_is_refused() -> None:
    # Both lateral stations at the rod's centre: nothing pushes the poles apart in y and z.
    reason = loop(head_coils_x=0.12, tail_coils_x=0.12).check()
    assert reason is not None and "coil layout refused" in reason


def test_an_unreachable_target_is_refused() -> None:
    assert "margin" in (loop(target=0.235).check() or "")
    lp = loop(target_y=0.01, target_z=0.01, lateral_stop=0.012)
    assert "lateral stop" in (lp.check() or "")
