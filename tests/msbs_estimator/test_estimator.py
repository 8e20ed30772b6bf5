"""Han's TD (Eqs. 19-20), the paper's estimator (Eqs. 21-24) and the LESO."""

import math

import numpy as np
import pytest

from msbs.estimation.estimators import EstimatorSettings, LesoEstimator, TdEstimator, make_estimator
from msbs.estimation.td import TrackingDifferentiator, fhan

GRID = [(e, x2) for e in np.linspace(-0.02, 0.02, 41) for x2 in np.linspace(-3, 3, 31)]


@pytest.mark.parametrize("r0,h0", [(2000.0, 5e-4), (50.0, 5e-3)])
def test_fhan_is_odd(r0: float, h0: float) -> None:
    for e, x2 in GRID:
        assert fhan(-e, -x2, r0, h0) == pytest.approx(-fhan(e, x2, r0, h0), abs=1e-12)


def test_fhan_is_bounded_by_r0_and_drives_the_error_to_zero() -> None:
    assert all(abs(fhan(e, x2, 100.0, 5e-4)) <= 100.0 for e, x2 in GRID)
    assert fhan(0.01, 0.0, 100.0, 5e-4) < 0 < fhan(-0.01, 0.0, 100.0, 5e-4)


def test_td_converges_to_a_step_in_about_the_minimum_time() -> None:
    td = TrackingDifferentiator(r0=100.0, h=5e-4)
    td.reset(0.0)
    n = 0
    while abs(td.x1 - 0.01) > 1e-9 or abs(td.x2) > 1e-6:
        td.update(0.01)
        n += 1
        assert n < 10000
    t_min = 2 * math.sqrt(0.01 / 100.0)  # bang-bang time of a double integrator
    assert n * 5e-4 == pytest.approx(t_min, rel=0.1)


def test_td_tracks_a_sine_and_its_derivative() -> None:
    h, w, amp = 5e-4, 2 * math.pi * 2, 0.005
    td = TrackingDifferentiator(r0=2000.0, h=h)
    errs = []
    for k in range(8000):
        t = k * h
        td.update(amp * math.sin(w * t))
        if t > 1.0:
            errs.append(td.x2 - amp * w * math.cos(w * (t + h)))
    assert np.sqrt(np.mean(np.square(errs))) < 0.01 * amp * w


def params(**over: object) -> EstimatorSettings:
    return EstimatorSettings.from_table("paper-sim", over)


def test_make_estimator_and_bad_inputs_leave_the_state_untouched() -> None:
    assert isinstance(make_estimator(params()), TdEstimator)
    est = make_estimator(params(estimator="leso"))
    assert isinstance(est, LesoEstimator)
    for _ in range(10):
        est.update(0.12, 1.0)
    before = (est.z1, est.z2, est.z3, est.disturbance)
    for bad in [
        (math.nan, 1.0, True, True),
        (0.12, math.inf, True, True),
        (0.12, 1.0, False, True),
        (0.12, 1.0, True, False),
    ]:
        est.update(*bad)
        assert not est.valid
        assert (est.z1, est.z2, est.z3, est.disturbance) == before


@pytest.mark.parametrize("kind", ["td", "leso"])
def test_open_loop_estimate_of_a_constant_force(kind: str) -> None:
    """Rod accelerating under a known current and a 0.2 N pull: f_d_hat -> -0.2 N.

    The pull nearly balances the coil's -0.18 N, so the rod (0.27 m/s^2) stays in the
    gap for the run: a position outside it is no sample at all."""
    p = params(estimator=kind)
    est = make_estimator(p)
    law = est.law
    m, dt = p.model.mass, p.control_period
    x, v, current, f_d = 0.12, 0.0, 4.0, -0.2
    for _ in range(1200):
        est.update(x, current)
        assert est.valid
        a = (law.gain(x) * current - f_d) / m
        x += v * dt + 0.5 * a * dt * dt
        v += a * dt
    assert 0.13 < x < 0.2
    assert est.disturbance == pytest.approx(f_d, abs=0.01)
