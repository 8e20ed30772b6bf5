"""Issue 22, item 3, estimator side: a position outside the gap is no sample, an estimate
the plant could not produce is refused (counted, the estimator re-initialised), and a
sensor gap longer than estimate_max_gap re-initialises it, its estimate invalid until it
has re-converged for estimate_window; none of it engages on a fault-free run."""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest

from msbs.control.dfcf import STATUS_OK, ControllerSettings, DfcfController
from msbs.estimation import estimators
from msbs.estimation.estimators import Estimator, EstimatorSettings, make_estimator
from msbs.loop import simulator
from msbs.loop.step import Loop
from msbs.plant.disturbance import DisturbanceSettings, make_profile
from msbs.plant.force import ForceLaw, PlantModel
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings


def primed(kind: str, preset: str = "paper-sim", n: int = 400, **over: object) -> Estimator:
    """An estimator that has taken `n` samples of a rod at rest at 0.12 m with 1 A."""
    est = make_estimator(EstimatorSettings.from_table(preset, {"estimator": kind, **over}))
    for _ in range(n):
        est.update(0.12, 1.0)
    assert est.valid
    return est


def state(est: Estimator) -> tuple[float, ...]:
    if isinstance(est, estimators.TdEstimator):
        return (est.td.x1, est.td.x2, est.accel.y, est.disturbance)
    assert isinstance(est, estimators.LesoEstimator)
    return (est.z1, est.z2, est.z3, est.bu, est.disturbance)


# ------------------------------------------------------------------ the position range


@pytest.mark.parametrize("kind", ["td", "leso"])
def test_a_position_outside_the_gap_is_no_sample(kind: str) -> None:
    # Issue 22: a 0.5 m position (outside the 0.24 m gap) was taken, a valid 10.7 N came out.
    est = primed(kind)
    before = state(est)
    for y in (0.5, -0.01, 0.24):
        assert est.update(y, 1.0) == before[-1]
        assert not est.valid and est.refusal == estimators.OUT_OF_RANGE
        assert state(est) == before
    assert est.counts[estimators.OUT_OF_RANGE] == 3
    assert "0.5 m outside the gap (0, 0.24) m" not in est.last_refusal  # the last one named
    assert "0.24 m outside the gap (0, 0.24) m" in est.last_refusal
    est.update(math.nan, 1.0)  # not a position at all: an invalid input, not out of range
    assert est.refusal == estimators.INVALID_INPUT
    assert est.counts[estimators.OUT_OF_RANGE] == 3
    est.update(0.12, 1.0)
    assert est.valid and est.counts["reinits"] == 0  # 4 samples: no gap to speak of


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
@pytest.mark.parametrize("mode", ["anti-series", "single"])
def test_the_estimator_the_controller_and_the_plant_share_one_range(preset: str, mode: str) -> None:
    law = ForceLaw(PlantModel.from_table(preset, {"coil_mode": mode}))
    d = law.d
    plant = Plant(PlantSettings.from_table(preset, {"coil_mode": mode}))
    ctl = DfcfController(ControllerSettings.from_table(preset, {"coil_mode": mode}))
    for y in (-1e-9, 0.0, 1e-9, d / 2, d - 1e-9, d, d + 1e-9, 5.0, math.nan, math.inf):
        plant.reset(y)
        # A new estimator each time: a jump from the last y would be refused for its rate.
        est = make_estimator(EstimatorSettings.from_table(preset, {"coil_mode": mode}))
        est.update(y, 0.0)
        cmd = ctl.update(y, 0.0)
        assert law.in_gap(y) == plant.in_gap == est.valid == (cmd.status == STATUS_OK), y


def test_the_force_bound_is_the_coils_peak_force_with_its_margin() -> None:
    for preset, peak in (("paper-sim", 0.0453), ("rig", 0.1554)):
        est = make_estimator(EstimatorSettings.from_table(preset))
        assert est.law.peak_gain() == pytest.approx(peak, rel=1e-3)
        assert est.force_bound == pytest.approx(2.0 * peak * 50.0, rel=1e-3)
        wide = make_estimator(
            EstimatorSettings.from_table(preset, {"estimate_force_margin": 3.0, "i_max": 10.0})
        )
        assert wide.force_bound == pytest.approx(3.0 * peak * 10.0, rel=1e-3)


# ------------------------------------------------------------------ implausible estimates


@pytest.mark.parametrize("kind", ["td", "leso"])
def test_an_estimate_beyond_the_coil_force_is_refused_and_reinitialises(kind: str) -> None:
    est = primed(kind)
    # 1000 A "measured": g I = -45 N, ten times what the coils can exert at i_max (the
    # TD's estimate jumps at once, the LESO's follows over a few samples).
    for _ in range(200):
        held = est.disturbance
        f = est.update(0.12, 1000.0)
        if not est.valid:
            break
        assert abs(f) <= est.force_bound  # never a valid estimate beyond the bound
    assert f == held
    assert not est.valid and est.refusal in (
        estimators.IMPLAUSIBLE_FORCE,
        estimators.IMPLAUSIBLE_RATE,
    )
    assert est.counts["reinits"] == 1 and est.reinit_cause == est.refusal
    assert "re-initialised" in est.last_refusal
    # Re-converging: invalid for the window, whatever the samples, then valid again.
    for _ in range(est.window):
        assert est.update(0.12, 1.0) == held
        assert not est.valid and est.refusal == estimators.SETTLING
    est.update(0.12, 1.0)
    assert est.valid and est.counts[estimators.SETTLING] == est.window
    assert est.disturbance == pytest.approx(est.law.gain(0.12) * 1.0, abs=1e-6)


def test_a_force_refusal_names_the_estimate_and_its_bound() -> None:
    est = primed("td", estimate_rate_limit=1e7)  # no rate bound in the way
    est.update(0.12, 1000.0)
    assert est.refusal == estimators.IMPLAUSIBLE_FORCE
    assert est.counts[estimators.IMPLAUSIBLE_FORCE] == 1
    assert "-45.3 N beyond the 4.53 N bound" in est.last_refusal


def test_a_jump_inside_the_gap_is_refused_for_its_rate() -> None:
    # A 10 mm CCD glitch inside the gap: the TD's estimate jumps ~2.2 N in one period,
    # under the 4.5 N force bound but far beyond 3000 N/s (1.5 N a period).
    est = primed("td")
    held = est.disturbance
    est.update(0.13, 1.0)
    assert not est.valid and est.refusal == estimators.IMPLAUSIBLE_RATE
    assert est.disturbance == held
    assert est.counts[estimators.IMPLAUSIBLE_RATE] == 1 and est.counts["reinits"] == 1
    assert "N/s, beyond the 3000 N/s bound" in est.last_refusal
    # The same jump is plausible to an estimator allowed 10x the rate.
    fast = primed("td", estimate_rate_limit=30000.0)
    fast.update(0.13, 1.0)
    assert fast.valid and abs(fast.disturbance - held) > 1.5


# ------------------------------------------------------------------ sensor gaps


def freeze(
    preset: str, controller: str, gap_s: float, t0: float = 3.5, duration: float = 5.0
) -> tuple[Estimator, list[tuple[float, float, float]]]:
    """A square-load run whose CCD stops for `gap_s` at `t0`: no samples (the estimator is
    told, `skip`), the controller's safe output meanwhile (0 V), and afterwards the
    estimate used only when valid, as the controller node does in real time. Returns the
    estimator and (t, f_d_hat, twin's) of every valid estimate after the gap, the twin an
    estimator of the same settings that saw every sample (no gap)."""
    v = simulator.settings(preset, "square", controller)
    dt = float(v["control_period"])
    plant = Plant(PlantSettings.from_values(v))
    ccd = CcdSensor(CcdSettings.from_values(v))
    amp = CurrentSensor(CurrentSensorSettings.from_values(v))
    profile = make_profile(DisturbanceSettings.from_values(v))
    ctl = DfcfController(ControllerSettings.from_values(v))
    est = make_estimator(EstimatorSettings.from_values(v))
    twin = make_estimator(EstimatorSettings.from_values(v))
    start, end = round(t0 / dt), round((t0 + gap_s) / dt)
    f_hat, missed = 0.0, 0
    after: list[tuple[float, float, float]] = []
    for k in range(round(duration / dt)):
        t = k * dt
        y, y_ok = ccd.sample(plant.x)
        i, i_ok = amp.sample(plant.i)
        f_twin = twin.update(y, i, y_ok, i_ok)
        if start <= k < end:
            u = ctl.safe(1).voltage
            missed += 1
        else:
            u = ctl.update(y, i, f_hat if est.valid else 0.0, y_ok, i_ok).voltage
            if missed:
                est.skip(missed)
                missed = 0
            f_hat = est.update(y, i, y_ok, i_ok)
            if k >= end and est.valid:
                after.append((t, f_hat, f_twin))
        plant.step(u, profile(t))
        assert plant.in_gap
    return est, after


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
@pytest.mark.parametrize("controller", ["dfcf", "leso"])
def test_after_a_long_sensor_gap_the_estimator_restarts_and_reconverges(
    preset: str, controller: str
) -> None:
    # Issue 22: after a frozen CCD the estimator went on from its old state: valid
    # estimates of -10 and -24.8 N under a 0.3 N load. 200 ms here (the rod survives the
    # 0 V meanwhile; 300 ms of 0 V lose it whatever the estimator does): before, valid
    # estimates of 17-308 N came out (12-2.5 N off the twin's after 50-100 ms gaps).
    est, after = freeze(preset, controller, 0.2)
    assert est.counts["reinits"] == 1 and est.reinit_cause == estimators.GAP
    assert "no valid sample for 400 periods" in est.last_refusal
    assert est.counts[estimators.SETTLING] == est.window
    window = est.settings.estimate_window
    assert after[0][0] >= 3.7 + window - 1e-9  # nothing valid while it re-converges
    # Re-converged: every valid estimate afterwards within 0.1 N of an estimator that saw
    # the rod the whole time (measured: 0.034 N paper-sim TD, 0.061 N rig TD, 0.012 N
    # LESO), although the rod is being caught again after a 45-73 mm drift.
    assert max(abs(f - f_twin) for _, f, f_twin in after) < 0.1


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
@pytest.mark.parametrize("controller", ["dfcf", "leso"])
@pytest.mark.parametrize("gap_s", [0.01, 0.0195])
def test_a_short_sensor_gap_is_ridden_through(preset: str, controller: str, gap_s: float) -> None:
    est, after = freeze(preset, controller, gap_s)
    assert est.counts["reinits"] == 0 and est.counts[estimators.SETTLING] == 0
    assert after[0][0] == pytest.approx(3.5 + gap_s)  # valid from the first sample after it
    # Bridged across the missed samples (Estimator._bridge), within 0.2 N of the twin that
    # saw them all; measured 0.012-0.062 N (10 ms) and 0.022-0.141 N (19.5 ms, 39 samples:
    # just under estimate_max_gap). Taken as if it followed the last sample at once, the
    # estimator's catch-up gave valid estimates 0.07-0.26 N and 0.44-1.1 N off.
    assert max(abs(f - f_twin) for _, f, f_twin in after) < 0.2


def test_a_gap_counts_invalid_samples_and_missed_ones_alike() -> None:
    est = primed("leso")
    est.skip(est.max_gap - 5)
    for _ in range(5):
        est.update(0.12, 1.0, y_valid=False)
    est.update(0.12, 1.0)  # exactly max_gap periods without a sample: ridden through
    assert est.valid and est.counts["reinits"] == 0
    est.skip(est.max_gap)
    est.update(0.12, 1.0, i_valid=False)  # one more: re-initialised on the next sample
    est.update(0.12, 1.0)
    assert not est.valid and est.counts["reinits"] == 1
    assert est.refusal == estimators.SETTLING


def test_no_gap_before_the_first_sample() -> None:
    # A late first sample (the sensor not publishing yet) is no stale state to reset.
    est = make_estimator(EstimatorSettings.from_table("paper-sim"))
    est.skip(10_000)
    est.update(0.12, 1.0)
    assert est.valid and est.counts["reinits"] == 0


# ------------------------------------------------------------------ fault-free runs


FAULT_FREE = [
    (preset, scenario, controller, {})
    for preset in ("paper-sim", "rig")
    for scenario, controller in (
        ("square", "dfcf"),
        ("random", "dfcf"),
        ("random", "dfcf-current"),
        ("aero", "dfcf"),
        ("random", "leso"),
        ("square", "leso"),
    )
] + [("paper-sim", "square", "dfcf", {"k_m": 105.0})]  # Fig. 8: limit-cycling in the gap


@pytest.mark.parametrize(("preset", "scenario", "controller", "over"), FAULT_FREE)
def test_no_bound_engages_on_a_fault_free_run(
    preset: str, scenario: str, controller: str, over: dict[str, object], monkeypatch: Any
) -> None:
    v = simulator.settings(preset, scenario, controller, over)
    # The loop simulate() runs (msbs.loop.step), built here so its estimator and
    # controller can be read after the run.
    loop = Loop.from_values(v)
    res = simulator.simulate(loop, 5.0)
    made = {"est": loop.controls.estimator, "ctl": loop.controls.controller}
    assert res.held_in_gap and len(res.t) == 10_000
    assert all(n == 0 for n in made["est"].counts.values()), made["est"].counts
    assert all(n == 0 for n in made["ctl"].counts.values()), made["ctl"].counts
    # ... with room: the largest estimate under half its bound, the fastest change under
    # a fifth of it.
    dt = float(v["control_period"])
    f = res.f_hat
    assert max(map(abs, f)) < 0.5 * made["est"].force_bound
    assert max(abs(b - a) for a, b in itertools.pairwise(f)) < 0.2 * 3000.0 * dt
