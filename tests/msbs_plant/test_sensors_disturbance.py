"""CCD and current sensor models, and the disturbance profiles."""

import math

import numpy as np
import pytest

from msbs.plant.disturbance import SCENARIOS, DisturbanceSettings, make_profile
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings


def sensor(**over: object) -> CcdSensor:
    return CcdSensor(CcdSettings.from_table("paper-sim", over))


def test_ccd_noise_and_quantisation() -> None:
    s = sensor(ccd_noise=2e-6, ccd_resolution=2.5e-6)
    ys = np.array([s.sample(0.12)[0] for _ in range(20000)])
    assert np.std(ys) == pytest.approx(2.2e-6, rel=0.15)  # noise + quantisation
    steps = ys / 2.5e-6
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_ccd_latency_in_whole_samples() -> None:
    s = sensor(ccd_noise=0.0, ccd_resolution=0.0, ccd_latency=3)
    out = [s.sample(float(k))[0] for k in range(10)]
    assert out[3:] == [float(k) for k in range(7)]


def test_ccd_dropouts_are_flagged_invalid() -> None:
    s = sensor(ccd_dropout=0.2)
    res = [s.sample(0.12) for _ in range(10000)]
    bad = [y for y, ok in res if not ok]
    assert 0.17 < len(bad) / len(res) < 0.23
    assert all(math.isnan(y) for y in bad)


def test_current_sensor_noise() -> None:
    s = CurrentSensor(CurrentSensorSettings.from_table("paper-sim", {"current_noise": 0.05}))
    ys = np.array([s.sample(3.0)[0] for _ in range(20000)])
    assert np.mean(ys) == pytest.approx(3.0, abs=0.003)
    assert np.std(ys) == pytest.approx(0.05, rel=0.05)


def profile(scenario: str, **over: object):
    return make_profile(
        DisturbanceSettings.from_table("paper-sim", {**SCENARIOS[scenario], **over})
    )


def test_square_wave_levels_period_and_duty() -> None:
    f = profile("square")
    assert f(0.99) == 0.0
    assert f(1.0) == 0.3 and f(1.99) == 0.3
    assert f(2.0) == 0.0 and f(2.99) == 0.0 and f(3.0) == 0.3
    g = profile("square", disturbance_duty=0.25, disturbance_period=4.0)
    ts = np.arange(1.0, 9.0, 0.001)
    assert np.mean([g(t) > 0 for t in ts]) == pytest.approx(0.25, abs=0.002)


def test_step_and_random() -> None:
    assert profile("step")(0.5) == 0.0 and profile("step")(1.5) == 0.098
    r1, r2 = profile("random"), profile("random")
    ts = np.arange(1.0, 3.0, 0.0005)
    v1 = np.array([r1(t) for t in ts])
    assert np.array_equal(v1, [r2(t) for t in ts])  # deterministic for a seed
    assert np.abs(v1).max() <= 0.4 and np.abs(v1).max() > 0.35
    assert len(np.unique(v1)) == pytest.approx(2.0 / 0.005, abs=2)  # one value per hold
    other = profile("random", disturbance_seed=99)
    assert not np.array_equal(v1, [other(t) for t in ts])


def test_aero_ramp_then_buffeting_around_the_mean() -> None:
    f = profile("aero", aero_ramp=0.5, aero_buffet=0.05)
    assert f(0.5) == 0.0
    assert abs(f(1.02)) < 0.05  # still on the ramp
    ts = np.arange(2.0, 12.0, 0.0005)
    v = np.array([f(t) for t in ts])
    assert np.mean(v) == pytest.approx(0.3, abs=0.02)
    assert np.std(v) == pytest.approx(0.05, rel=0.2)
