"""Force law (Eqs. 2-9): magnitudes against Table 1 and the shape of Fig. 3."""

import math

import numpy as np
import pytest

from msbs.params import PLANT_PARAMS
from msbs.plant.force import ForceLaw, PlantModel

TABLE_1 = {10: 0.42, 20: 0.78, 30: 1.1, 40: 1.48, 50: 2.1}  # current [A] -> force [N]


def law(preset: str, **over: object) -> ForceLaw:
    return ForceLaw(PlantModel.from_table(preset, over))


def test_c1_and_moment_match_the_model_page() -> None:
    p = PLANT_PARAMS.defaults("paper-sim")
    a1, l1 = p["rod_radius"], p["rod_length"]
    moment = 2 * math.sqrt(a1**2 + l1**2) * p["remanence"] * math.pi * a1**2
    assert moment == pytest.approx(9.06e-6, rel=1e-3)
    assert law("paper-sim").c1 == pytest.approx(4.72e-4, rel=1e-3)


@pytest.mark.parametrize("current,measured", sorted(TABLE_1.items()))
def test_rig_force_within_10_percent_of_table_1(current: int, measured: float) -> None:
    f = law("rig")
    force = abs(f.force(f.d / 2, current))
    assert force == pytest.approx(measured, rel=0.10)


def test_gain_at_midpoints() -> None:
    assert law("rig").gain(0.156) == pytest.approx(-0.0399, abs=1e-4)
    assert law("paper-sim").gain(0.12) == pytest.approx(-0.0453, abs=1e-4)


def test_fig3_shape_each_coil_and_sum() -> None:
    f = law("paper-sim")
    xs = np.linspace(0.01, f.d - 0.01, 200)
    coil0 = np.array([50 * f.coil(x) for x in xs])
    coil9 = np.array([-50 * f.coil(x - f.d) for x in xs])
    total = np.array([f.force(x, 50) for x in xs])
    np.testing.assert_allclose(total, coil0 + coil9, rtol=1e-12)
    # Anti-series: both coils push the same way, so the sum exceeds either alone.
    assert np.all(coil0 < 0) and np.all(coil9 < 0)
    assert np.all(np.abs(total) > np.abs(coil0)) and np.all(np.abs(total) > np.abs(coil9))
    # Each coil's pull peaks near a2 / 2 from its plane (a dipole's gradient), then fades;
    # the pair is symmetric about d/2.
    assert 0.08 < xs[np.argmax(np.abs(coil0))] < 0.12
    assert np.all(np.diff(np.abs(coil0[xs > 0.12])) < 0)
    np.testing.assert_allclose(total, total[::-1], rtol=1e-9)
    # Nonlinear in x: the force varies by more than 5 % across the gap.
    assert np.ptp(total) > 0.05 * np.abs(total).max()


def test_single_coil_mode_is_eq_12() -> None:
    f = law("paper-sim", coil_mode="single")
    assert f.gain(0.12) == pytest.approx(f.coil(0.12))
