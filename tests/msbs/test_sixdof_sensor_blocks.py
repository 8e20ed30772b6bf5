"""The 6-DOF sensors' noise drawn in blocks (msbs.sixdof.sensor; docs/model-6dof.md Sections
10 and 13): kept flat for the loop's speed (no list per sample for the cyclic GC), the
samples are still the numbers of one draw per sample, across a block's end, for the ten
current sensors and C1's y, z, pitch and yaw, with and without dropouts."""

from __future__ import annotations

import math

import numpy as np

from msbs.sixdof.sensor import (
    CoilCurrentSensor,
    CoilCurrentSettings,
    PoseSensor,
    PoseSensorSettings,
)

# A pose near hover, and ten currents: the noise rides on them.
POSE = (0.12, 2e-4, -3e-4, 4e-3, -5e-3)
CURRENTS = [0.25 * k - 1.0 for k in range(10)]


def test_current_noise_is_one_draw_per_sample_across_a_block() -> None:
    n = 4 * CoilCurrentSensor.BLOCK + 7  # across four blocks into a fifth
    sensor = CoilCurrentSensor(CoilCurrentSettings(current_noise=0.01, sensor_seed=3), 10)
    draws = 0.01 * np.random.default_rng(3 + 1).standard_normal((n, 10))
    for k in range(n):
        out, ok = sensor.sample(CURRENTS)
        assert ok
        assert out == [c + e for c, e in zip(CURRENTS, draws[k].tolist(), strict=True)], k


def _pose_reference(s: PoseSensorSettings, n: int, dropout: bool) -> list[list[float]]:
    """C1's y, z, pitch, yaw for `n` samples from the generator of the module docstring:
    per block the noise, then the dropout uniforms when a dropout is set."""
    axes = ("y", "z", "pitch", "yaw")
    sigma = np.array([getattr(s, f"pose_{a}_noise") for a in axes])
    steps = [getattr(s, f"pose_{a}_resolution") for a in axes]
    drop = np.array([getattr(s, f"pose_{a}_dropout") for a in axes])
    rng = np.random.default_rng(s.sensor_seed + 100)
    out: list[list[float]] = []
    while len(out) < n:
        noise = (rng.standard_normal((PoseSensor.BLOCK, 4)) * sigma).tolist()
        lost = (rng.random((PoseSensor.BLOCK, 4)) < drop).tolist() if dropout else None
        for j, row in enumerate(noise):
            values = [round((POSE[i + 1] + row[i]) / steps[i]) * steps[i] for i in range(4)]
            if lost is not None:
                values = [math.nan if lost[j][i] else v for i, v in enumerate(values)]
            out.append(values)
    return out[:n]


def test_pose_noise_is_one_draw_per_sample_across_a_block() -> None:
    n = PoseSensor.BLOCK + 7
    for over in ({"sensor_seed": 5}, {"sensor_seed": 6, "pose_z_dropout": 0.2}):
        s = PoseSensorSettings.from_table("paper-sim", over)
        c1 = PoseSensor(s)
        want = _pose_reference(s, n, dropout="pose_z_dropout" in over)
        for k in range(n):
            values, valid = c1.sample(POSE)
            got = values[1:]
            assert [math.isnan(v) for v in got] == [not ok for ok in valid[1:]], k
            assert [v if ok else None for v, ok in zip(got, valid[1:], strict=True)] == [
                None if math.isnan(v) else v for v in want[k]
            ], k
