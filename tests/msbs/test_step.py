"""The loop's one definition (msbs.loop.step): the order and timing of one period, that
`simulate` records exactly `Loop.step`'s periods, that the `Controls` half alone re-runs
them, and that ClosedLoop's Jacobian is the linearisation of that very step."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from msbs.control.dfcf import Command, ControllerSettings, DfcfController
from msbs.control.oracle import OracleEstimator, is_oracle
from msbs.estimation.estimators import Estimator, EstimatorSettings, make_estimator
from msbs.loop.simulator import settings, simulate
from msbs.loop.stability import ClosedLoop, state_refs
from msbs.loop.step import Controls, Loop, PlantSide
from msbs.plant.model import Plant, PlantSettings

NOISY = {"ccd_noise": 2e-5, "current_noise": 0.01}


def test_one_period_samples_commands_with_last_estimate_estimates_then_holds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The calls of three periods, in order: CCD, current sensor, controller (with the
    estimate the estimator returned one period before: 0 at first), estimator, plant."""
    loop = Loop.from_values(settings("paper-sim", "square", "dfcf", NOISY))
    calls: list[tuple[str, tuple[object, ...], Any]] = []
    side, controls = loop.plant_side, loop.controls
    assert side.ccd is not None and side.current_sensor is not None

    def spy(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(*args: object) -> Any:
            out = fn(*args)
            calls.append((name, args, out))
            return out

        return wrapped

    monkeypatch.setattr(side.ccd, "sample", spy("ccd", side.ccd.sample))
    monkeypatch.setattr(side.current_sensor, "sample", spy("current", side.current_sensor.sample))
    monkeypatch.setattr(
        controls.controller, "update", spy("controller", controls.controller.update)
    )
    monkeypatch.setattr(controls.estimator, "update", spy("estimator", controls.estimator.update))
    monkeypatch.setattr(Plant, "step", spy("plant", Plant.step))
    estimate = 0.0
    for k, f_d in enumerate((0.0, 0.1, 0.2)):
        x, i = loop.plant.x, loop.plant.i
        period = loop.step(f_d)
        names = [c[0] for c in calls]
        assert names == ["ccd", "current", "controller", "estimator", "plant"], names
        (_c, (x_s,), (y, y_ok)), (_i, (i_s,), (i_m, i_ok)), ctl, est, plant = calls
        assert (x_s, i_s) == (x, i)  # the plant sampled at the period's start
        assert ctl[1] == (y, i_m, estimate, y_ok, i_ok), f"period {k}: the estimate of k-1"
        assert est[1] == (y, i_m, y_ok, i_ok)
        command = ctl[2]
        assert isinstance(command, Command)
        assert plant[1] == (side.plant, command.voltage, f_d)  # held over the period
        assert (period.x, period.y, period.voltage, period.f_d) == (x, y, command.voltage, f_d)
        assert period.f_hat == est[2] == controls.f_hat
        estimate = period.f_hat
        calls.clear()


@pytest.mark.parametrize("controller", ["pid", "dfcf", "leso", "oracle"])
def test_simulate_records_the_periods_of_loop_step(controller: str) -> None:
    values = settings("paper-sim", "square", controller, NOISY)
    res = simulate(values, 0.5)
    loop = Loop.from_values(values)
    periods = [loop.advance() for _ in range(len(res.t))]
    assert [p.x for p in periods] == res.x
    assert [p.y for p in periods] == res.y
    assert [p.current_measured for p in periods] == res.current_measured
    assert [p.voltage for p in periods] == res.voltage
    assert [p.f_hat for p in periods] == res.f_hat
    assert [p.t for p in periods] == res.t
    # simulate() of a Loop is the same run.
    again = simulate(Loop.from_values(values), 0.5)
    assert again.x == res.x and again.metrics()["swing_mm"] == res.metrics()["swing_mm"]


def test_simulate_refuses_a_loop_it_cannot_run() -> None:
    values = settings("paper-sim", "square", "dfcf")
    used = Loop.from_values(values)
    used.advance()
    with pytest.raises(ValueError, match="already run 1 periods"):
        simulate(used, 0.1)
    with pytest.raises(ValueError, match="belong in Loop.from_values"):
        simulate(Loop.from_values(values), 0.1, plant_values=values)
    bare = Loop(used.plant_side, used.controls)
    with pytest.raises(ValueError, match="values and profile"):
        simulate(bare, 0.1)
    with pytest.raises(ValueError, match="no disturbance profile"):
        bare.advance()


def test_the_controls_half_alone_re_runs_a_run_from_its_samples() -> None:
    """What a replay does (msbs_report.replay): the recorded y and I into a fresh
    `Controls` give the run's commands and estimates bit for bit."""
    values = settings("paper-sim", "random", "leso", NOISY)
    loop = Loop.from_values(values)
    periods = [loop.advance() for _ in range(2000)]
    ctl = DfcfController(ControllerSettings.from_values(values))
    controls = Controls(make_estimator(EstimatorSettings.from_values(values)), ctl)
    for p in periods:
        c = controls.update(p.y, p.current_measured, p.y_valid, p.i_valid)
        assert (c.voltage, c.current_reference, controls.f_hat) == (
            p.voltage,
            p.current_reference,
            p.f_hat,
        )


# -- ClosedLoop is the linearisation of Loop.step ---------------------------------------


class _Truth:
    """The oracle's true disturbance: the input of the step being taken."""

    f = 0.0

    def __call__(self, _t: float) -> float:
        return self.f


def _at_target(values: dict[str, object]) -> tuple[Loop, _Truth]:
    """Loop.step with ideal sensors, at rest at the target, filters primed (3 periods)."""
    c = ControllerSettings.from_values(values)
    plant = Plant(PlantSettings.from_values(values))
    plant.reset(c.gains.target)
    truth = _Truth()
    est: Estimator | OracleEstimator = (
        OracleEstimator(truth, c.control_period)
        if is_oracle(values)
        else make_estimator(EstimatorSettings.from_values(values))
    )
    ctl = DfcfController(c)
    ctl.excitation = None
    loop = Loop(PlantSide(plant), Controls(est, ctl))
    for _ in range(3):
        loop.step(0.0)
    return loop, truth


def _state(loop: Loop) -> np.ndarray:
    return np.array([getattr(o, n) for o, n in state_refs(loop)], dtype=float)


def _stepped(base: tuple[Loop, _Truth], dx: np.ndarray, f_d: float) -> np.ndarray:
    loop, truth = copy.deepcopy(base)  # an independent copy, not ClosedLoop's restore
    for (o, n), v in zip(state_refs(loop), _state(loop) + dx, strict=True):
        setattr(o, n, float(v))
    truth.f = f_d
    loop.step(f_d)
    return _state(loop)


# Central differences: truncation O(h^2) (the force law's curvature over 1e-6 m is
# ~1e-12 relative); the estimator states are linear, and h = 1e-6 keeps their effect
# through the position-sized intermediates (|x| ~ 0.16 m, ulp 2.8e-17) far above rounding.
_H = 1e-6
_H_F = 1e-3  # [N]: the step is affine in f_d


def _central(
    values: dict[str, object], step: Callable[..., np.ndarray] = _stepped
) -> tuple[np.ndarray, np.ndarray]:
    base = _at_target(values)
    n = len(_state(base[0]))
    a = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = _H
        a[:, j] = (step(base, e, 0.0) - step(base, -e, 0.0)) / (2 * _H)
    zero = np.zeros(n)
    b = (step(base, zero, _H_F) - step(base, zero, -_H_F)) / (2 * _H_F)
    return a, b.reshape(n, 1)


def _tolerance(a: np.ndarray) -> float:
    """ClosedLoop's forward differences (eps 1e-9) round every intermediate near the
    position (|x| ~ 0.16 m) to 2.8e-17 m, 2.8e-8 of the perturbation, and the loop
    multiplies that by up to max|A| (~6e4-2.4e5 here); 1e-6 max|A| leaves ~35 such
    roundings per entry (measured: 5e-10 max|A| for the PID loops, 1.4e-8 for the LESO).
    A wrong timing moves entries by O(1) (test below): far above it."""
    return 1e-6 * float(np.max(np.abs(a)))


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
@pytest.mark.parametrize("controller", ["pid", "dfcf", "dfcf-current", "leso", "oracle"])
def test_closed_loop_is_the_linearisation_of_loop_step(preset: str, controller: str) -> None:
    values = settings(preset, "square", controller)
    lin = ClosedLoop.from_values(values)
    a_lin, b_lin, c_lin = lin.state_space()
    a, b = _central(values)
    tol = _tolerance(a_lin)
    assert np.max(np.abs(a - a_lin)) < tol
    assert np.max(np.abs(b - b_lin)) < 1e-6 * float(np.max(np.abs(b_lin)))
    assert c_lin[0, 0] == 1.0 and state_refs(_at_target(values)[0])[0][1] == "x"
    rho = float(np.max(np.abs(np.linalg.eigvals(a))))
    assert rho == pytest.approx(lin.spectral_radius(), abs=1e-6)


def test_a_step_with_another_timing_is_told_apart() -> None:
    """The check can fail: the estimator first and its fresh estimate used at once (no
    one-period delay) gives a Jacobian far outside the tolerance."""

    def fresh_estimate(base: tuple[Loop, _Truth], dx: np.ndarray, f_d: float) -> np.ndarray:
        loop, truth = copy.deepcopy(base)
        for (o, n), v in zip(state_refs(loop), _state(loop) + dx, strict=True):
            setattr(o, n, float(v))
        truth.f = f_d
        p, controls = loop.plant, loop.controls
        controls.f_hat = controls.estimator.update(p.x, p.i)
        u = controls.controller.update(p.x, p.i, controls.f_hat).voltage
        p.step(u, f_d)
        return _state(loop)

    values = settings("paper-sim", "square", "dfcf")
    a_lin = ClosedLoop.from_values(values).jacobian()
    a, _b = _central(values, fresh_estimate)
    assert np.max(np.abs(a - a_lin)) > 1e3 * _tolerance(a_lin)
