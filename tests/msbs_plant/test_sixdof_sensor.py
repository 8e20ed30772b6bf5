"""C1 as a pose sensor and the ten coil current sensors (msbs.sixdof.sensor,
docs/model-6dof.md Section 10): the x channel is today's CCD sample for sample, every other
axis has its own noise, quantisation, latency and dropouts, and bad input is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.params import SENSOR_PARAMS
from msbs.plant.sensors import CcdSensor, CcdSettings
from msbs.sixdof.sensor import (
    POSE_AXES,
    POSE_SENSOR_PARAMS,
    CoilCurrentSensor,
    CoilCurrentSettings,
    PoseSensor,
    PoseSensorSettings,
)

HOVER = (0.12, 0.0, 0.0, 0.0, 0.0)


def sensor(**over: object) -> PoseSensor:
    return PoseSensor(PoseSensorSettings.from_table("paper-sim", over))


def run(s: PoseSensor, n: int, pose: tuple[float, ...] = HOVER) -> tuple[np.ndarray, np.ndarray]:
    values, valid = zip(*(s.sample(pose) for _ in range(n)), strict=True)
    return np.array(values), np.array(valid)


def test_x_channel_is_todays_ccd_sample_for_sample() -> None:
    # Noise, quantisation, a latency line and dropouts: all of the CCD's, in its order.
    over = {"ccd_noise": 3e-6, "ccd_latency": 2, "ccd_dropout": 0.05, "sensor_seed": 9}
    ccd = CcdSensor(CcdSettings.from_table("paper-sim", over))
    c1 = sensor(**over)
    xs = 0.12 + 1e-4 * np.sin(np.arange(400) / 20.0)
    for x in xs:
        want = ccd.sample(float(x))
        got = c1.sample((float(x), 0.0, 0.0, 0.0, 0.0))
        assert got[1][0] == want[1]
        assert got[0][0] == want[0] or (math.isnan(got[0][0]) and math.isnan(want[0]))


def test_x_defaults_are_the_ccds_and_every_axis_has_its_own() -> None:
    for name in ("ccd_noise", "ccd_resolution", "ccd_latency", "ccd_dropout"):
        assert POSE_SENSOR_PARAMS[name] is SENSOR_PARAMS[name]  # one definition
    s = PoseSensorSettings.from_table("paper-sim")
    assert (s.pose_y_noise, s.pose_z_noise) == (5e-6, 5e-6)
    assert (s.pose_pitch_noise, s.pose_yaw_noise) == (5e-5, 5e-5)
    assert s.pose_y_resolution == s.ccd_resolution == 2.5e-6
    assert s.pose_pitch_resolution == 2.5e-5
    for axis in POSE_AXES[1:]:
        assert getattr(s, f"pose_{axis}_latency") == 0
        assert getattr(s, f"pose_{axis}_dropout") == 0.0


def test_each_axis_has_its_noise_and_its_quantisation_step() -> None:
    values, valid = run(sensor(sensor_seed=3), 6000, (0.12, 1e-4, -2e-4, 3e-3, -1e-3))
    assert valid.all()
    sigma = (2e-6, 5e-6, 5e-6, 5e-5, 5e-5)
    step = (2.5e-6, 2.5e-6, 2.5e-6, 2.5e-5, 2.5e-5)
    truth = (0.12, 1e-4, -2e-4, 3e-3, -1e-3)
    for j in range(5):
        col = values[:, j]
        # Quantised to the axis's own step ...
        np.testing.assert_allclose(col / step[j], np.round(col / step[j]), atol=1e-6)
        # ... around the truth with the axis's own rms (quantisation adds step^2 / 12).
        rms = math.sqrt(sigma[j] ** 2 + step[j] ** 2 / 12)
        assert abs(float(col.mean()) - truth[j]) < 4 * rms / math.sqrt(6000) + step[j] / 2
        assert float(col.std()) == pytest.approx(rms, rel=0.06)
    # The axes' noises are independent of each other.
    corr = np.corrcoef(values[:, 1:].T)
    assert np.abs(corr - np.eye(4)).max() < 0.06


def test_latency_delays_one_axis_alone() -> None:
    s = sensor(pose_pitch_latency=3, pose_pitch_noise=0.0, pose_y_noise=0.0, ccd_noise=0.0)
    poses = [(0.12, 1e-4 * k, 0.0, 2.5e-4 * k, 0.0) for k in range(10)]
    out = [s.sample(p)[0] for p in poses]
    ys = [o[1] for o in out]
    pitches = [o[3] for o in out]
    assert ys == pytest.approx([p[1] for p in poses], abs=1.25e-6)  # no latency on y
    # The first sample is held until three have come in, then sample k - 3 (the CCD's line).
    assert pitches[:4] == pytest.approx([0.0] * 4, abs=1e-12)
    assert pitches[4:] == pytest.approx([p[3] for p in poses[1:7]], abs=1.25e-5)


def test_dropouts_are_per_axis_nan_and_flagged() -> None:
    values, valid = run(sensor(pose_yaw_dropout=0.2, sensor_seed=4), 5000)
    assert valid[:, :4].all()
    lost = ~valid[:, 4]
    assert lost.mean() == pytest.approx(0.2, abs=0.02)
    assert np.isnan(values[lost, 4]).all()
    assert np.isfinite(values[~lost, 4]).all()


def test_bad_input_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="5 values"):
        sensor().sample((0.12, 0.0, 0.0))
    with pytest.raises(ValueError, match="pose_y_noise"):
        PoseSensorSettings.from_table("paper-sim", {"pose_y_noise": -1.0})
    amp = CoilCurrentSensor(CoilCurrentSettings.from_table("paper-sim"))
    with pytest.raises(ValueError, match="10 coil currents"):
        amp.sample([0.0] * 9)


def test_coil_current_sensors_have_independent_noise_and_flag_non_finite() -> None:
    amp = CoilCurrentSensor(CoilCurrentSettings.from_table("paper-sim", {"sensor_seed": 2}))
    truth = [float(k) for k in range(10)]
    draws = np.array([amp.sample(truth)[0] for _ in range(6000)]) - truth
    assert draws.std(axis=0) == pytest.approx([0.01] * 10, rel=0.06)
    assert np.abs(np.corrcoef(draws.T) - np.eye(10)).max() < 0.06
    assert amp.sample([math.nan, *truth[1:]])[1] is False
    quiet = CoilCurrentSensor(CoilCurrentSettings.from_table("paper-sim", {"current_noise": 0}))
    assert quiet.sample(truth) == (truth, True)
