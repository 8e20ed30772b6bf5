"""The 6-DOF period on the loop's one definition (msbs.sixdof.step, msbs.loop.step): the
call order and the estimate's delay (spied), simulate_6dof recording exactly the periods of
SixDofLoop.step, the halves being msbs.loop.step's, and the ideal sensors."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from msbs.loop.step import PeriodControls
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.simulator import settings_6dof, simulate_6dof
from msbs.sixdof.step import SixDofControls, SixDofLoop, SixDofPlantSide


def test_one_period_samples_commands_with_last_estimates_estimates_then_holds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Three periods: C1, the current sensors, the controller (with the estimates the
    estimator returned one period before: zeros at first), the estimator, the plant."""
    loop = SixDofLoop.from_values(settings_6dof("paper-sim", "pitch-step", "dfcf"))
    side, controls = loop.plant_side, loop.controls
    assert isinstance(controls, PeriodControls)
    assert side.c1 is not None and side.amps is not None
    calls: list[tuple[str, tuple[Any, ...], Any]] = []

    def spy(name: str, fn: Callable[..., Any], keep: Callable[[Any], Any] = lambda v: v) -> Any:
        def wrapped(*args: Any) -> Any:
            out = fn(*args)
            calls.append((name, tuple(keep(a) for a in args), keep(out)))
            return out

        return wrapped

    def copy(v: Any) -> Any:  # the estimator returns (and next mutates) one list
        return list(v) if isinstance(v, list) else v

    monkeypatch.setattr(side, "c1", _Proxy(side.c1, spy("c1", side.c1.sample)))
    monkeypatch.setattr(side, "amps", _Proxy(side.amps, spy("amps", side.amps.sample)))
    ctl, est = controls.controller, controls.estimator
    monkeypatch.setattr(
        controls, "controller", _Proxy(ctl, spy("controller", ctl.update, copy), "update")
    )
    monkeypatch.setattr(
        controls, "estimator", _Proxy(est, spy("estimator", est.update, copy), "update")
    )
    monkeypatch.setattr(LoopPlant, "step", spy("plant", LoopPlant.step))
    estimate = [0.0] * 5
    for k in range(3):
        pose, currents = loop.plant.pose, list(loop.plant.currents)
        period = loop.advance()
        assert [c[0] for c in calls] == ["c1", "amps", "controller", "estimator", "plant"]
        (_a, (pose_s,), (y, y_ok)), (_b, (cur_s,), (i_m, i_ok)), c, e, p = calls
        assert pose_s == pose and list(cur_s) == currents  # sampled at the period's start
        assert c[1] == (y, i_m, estimate, y_ok, i_ok), f"period {k}: the estimates of k-1"
        assert e[1] == (y, i_m, y_ok, i_ok)
        assert p[1][1] == period.command.voltages  # held over the period
        assert (period.pose, period.y, period.f_hat) == (pose, y, e[2])
        assert period.t == k * loop.plant.dt
        estimate = e[2]
        calls.clear()


class _Proxy:
    """An object whose `sample` (or `update`) is a spy, the rest the real one's."""

    def __init__(self, real: object, fn: Callable[..., Any], name: str = "sample") -> None:
        self._real = real
        setattr(self, name, fn)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


@pytest.mark.parametrize(
    "scenario,over",
    [("square", {}), ("y-step", {"estimate_axes": "all", "estimate_gain": 0.5})],
)
def test_simulate_records_the_periods_of_sixdof_loop_step(
    scenario: str, over: dict[str, object]
) -> None:
    values = settings_6dof("paper-sim", scenario, "dfcf", over)
    res = simulate_6dof(values, 0.3, check=False)
    loop = SixDofLoop.from_values(values)
    periods = [loop.advance() for _ in range(len(res.t))]
    np.testing.assert_array_equal(res.t, [p.t for p in periods])
    np.testing.assert_array_equal(res.pose, [p.pose for p in periods])
    np.testing.assert_array_equal(res.measured, [p.y for p in periods])
    np.testing.assert_array_equal(res.loads, [p.loads for p in periods])
    # The command and the estimator's list are reused: the record keeps them as they were.
    last = periods[-1]
    np.testing.assert_array_equal(res.voltages[-1], last.command.voltages)
    np.testing.assert_array_equal(res.estimates[-1], last.f_hat)


def test_the_halves_are_the_loops_and_ideal_sensors_pass_the_truth() -> None:
    loop = SixDofLoop.from_values(settings_6dof("paper-sim", "hover", "dfcf"))
    assert isinstance(loop.controls, SixDofControls)
    assert loop.controls.f_hat == [0.0] * 5  # the first command sees no estimate
    ideal = SixDofPlantSide(loop.plant)
    y, y_ok, i, i_ok = ideal.sample()
    assert y == list(loop.plant.pose) and y_ok == [True] * 5
    assert i == loop.plant.currents and i_ok is True
    with pytest.raises(ValueError, match="no loads"):
        SixDofLoop(ideal, loop.controls).advance()
