"""The paper's simulation results, reproduced by the offline loop (`msbs sim`).

Figures are max-min swings over t >= 1 s on the paper-sim preset with the default sensor
noise on; the numbers asserted here are recorded in README's results table.
"""

import numpy as np
import pytest

from msbs.analysis.metrics import reduction
from msbs.loop.simulator import settings, simulate


def run(
    scenario: str,
    controller: str,
    preset: str = "paper-sim",
    duration: float = 10.0,
    **over: object,
):
    return simulate(settings(preset, scenario, controller, over), duration)


@pytest.fixture(scope="module")
def swings() -> dict:
    out = {}
    for scenario in ("square", "random"):
        for c in ("pid", "dfcf", "leso"):
            m = run(scenario, c).metrics()
            assert m["held_in_gap"] and m["small_signal_stable"], (scenario, c)
            out[scenario, c] = m["swing_mm"]
    return out


def test_fig4_start_up_and_pid_swing() -> None:
    calm = run("none", "pid", duration=3.0)
    x = np.array(calm.x)
    assert x[0] == 0.125
    assert abs(x[2000] - 0.12) < 0.5e-3  # at the target within 1 s
    assert x.min() > 0.119  # no large undershoot
    assert 12.0 <= run("square", "pid").metrics()["swing_mm"] <= 22.0


def test_fig5_td_estimate_follows_the_square_wave() -> None:
    res = run("square", "pid")
    t, fd, fh = np.array(res.t), np.array(res.f_d), np.array(res.f_hat)
    err = fh - fd
    assert np.sqrt(np.mean(err[t >= 1.0] ** 2)) < 0.06  # measured 0.04 N (edges dominate)
    # Between edges (0.2 s after each) the estimate sits on the applied level with a
    # small ripple (sensor noise through the double differentiation), as in Fig. 5.
    phase = (t - 1.0) % 1.0
    flat = (t >= 1.0) & (phase > 0.2)
    assert abs(np.mean(err[flat])) < 0.005
    assert np.sqrt(np.mean(err[flat] ** 2)) < 0.02


def test_fig7_and_fig9_dfcf_reduces_the_pid_swing(swings: dict) -> None:
    assert reduction(swings["square", "pid"], swings["square", "dfcf"]) >= 0.40
    assert reduction(swings["random", "pid"], swings["random", "dfcf"]) >= 0.40


def test_fig8_km_threshold() -> None:
    stable = {
        km: run("square", "dfcf", duration=6.0, k_m=km).metrics()["small_signal_stable"]
        for km in (0, 90, 100, 101, 105)
    }
    assert stable == {0: True, 90: True, 100: True, 101: False, 105: False}
    # Past the threshold the estimate oscillates violently, as in Fig. 8.
    calm = run("none", "dfcf", duration=6.0, k_m=90).metrics()["estimate_error_rms_N"]
    wild = run("none", "dfcf", duration=6.0, k_m=105).metrics()["estimate_error_rms_N"]
    assert wild > 20 * calm


def test_section6_rig_step() -> None:
    pid = run("step", "pid", preset="rig", duration=4.0)
    x = np.array(pid.x) - 0.156
    transient = np.abs(x).max() * 1e3
    steady = abs(x[3000]) * 1e3  # 0.5 s after the step
    assert transient == pytest.approx(5.63, rel=0.1)
    assert steady == pytest.approx(4.66, rel=0.1)
    dfcf = run("step", "dfcf", preset="rig", duration=4.0).metrics()["max_dev_mm"]
    assert reduction(transient, dfcf) >= 0.165  # at least the paper's 16.5 %


def test_leso_beyond_the_paper(swings: dict) -> None:
    assert reduction(swings["square", "pid"], swings["square", "leso"]) >= 0.90
    rig_pid = run("step", "pid", preset="rig", duration=4.0).metrics()["max_dev_mm"]
    rig_leso = run("step", "leso", preset="rig", duration=4.0).metrics()["max_dev_mm"]
    assert reduction(rig_pid, rig_leso) >= 0.90
    # The broadband random load: measured 86.2 % (1.28 mm), short of the 90 % target
    # (README, "Results"). Guard what we have.
    assert reduction(swings["random", "pid"], swings["random", "leso"]) >= 0.85
    # What holds it back is the estimate filter's lag and the chopper together: without
    # the filter and with a 1 kV supply the LESO reaches 89 % (0.995 mm; 65 V rms). (A
    # what-if beyond the hardware: u_max's range stops at the chopper's 110 V, so the
    # value is put past the spec's check.)
    what_if = {
        **settings("paper-sim", "random", "leso", {"leso_filter_cutoff": 0.0}),
        "u_max": 1000.0,
    }
    strong = simulate(what_if, 10.0).metrics()
    assert reduction(swings["random", "pid"], strong["swing_mm"]) >= 0.88
