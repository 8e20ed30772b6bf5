"""Plant integrator, saturations and the gap stop."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from msbs.plant.force import ForceLaw
from msbs.plant.model import Plant, PlantSettings


def params(**over: object) -> PlantSettings:
    return PlantSettings.from_table("paper-sim", over)


def test_rk4_matches_a_tight_reference_solution() -> None:
    p = params()
    plant = Plant(p)
    law = ForceLaw(p.model)
    dt = p.control_period
    voltages = [3.0 * math.sin(2 * math.pi * 5 * k * dt) for k in range(1000)]
    f_d = 0.002

    def rhs(t: float, s: np.ndarray) -> list[float]:
        u = voltages[min(int(t / dt), len(voltages) - 1)]
        x, v, i = s
        return [v, (law.gain(x) * i - f_d) / p.model.mass, (u - p.resistance * i) / p.inductance]

    state = np.array([plant.x, 0.0, 0.0])
    for k, u in enumerate(voltages):
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), state, rtol=1e-11, atol=1e-13)
        state = sol.y[:, -1]
        plant.step(u, f_d)
    assert plant.x == pytest.approx(state[0], abs=1e-9)
    assert plant.i == pytest.approx(state[2], rel=1e-7)


def test_voltage_and_current_limits() -> None:
    plant = Plant(params(i_max=5.0))
    for _ in range(4000):
        plant.step(1e4, 0.0)
        assert abs(plant.u) <= 110.0
        assert abs(plant.i) <= 5.0 + 1e-12
    assert plant.current_limited


def test_rod_leaving_the_gap_rests_on_the_stop() -> None:
    plant = Plant(params())
    for _ in range(20000):
        plant.step(0.0, 0.5)  # an unopposed push towards coil 0
    assert not plant.in_gap
    assert plant.x == 0.0 and plant.v == 0.0


def test_non_finite_inputs_are_refused() -> None:
    plant = Plant(params())
    with pytest.raises(ValueError, match="voltage"):
        plant.step(math.nan, 0.0)
    with pytest.raises(ValueError, match="disturbance"):
        plant.step(0.0, math.inf)
    assert plant.k == 0
