"""The balance core: anti-alias design, decimation, stamping, bad input; its accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.analysis.balance_accuracy import balance_values, load_accuracy, sine_gain
from msbs.balance.model import Balance, design, run
from msbs.balance.params import BALANCE_PARAMS
from msbs.loop.simulator import settings, simulate
from msbs.params import ParamError


def params(**over: object) -> dict[str, object]:
    return BALANCE_PARAMS.resolve("paper-sim", over)


def test_filter_attenuates_above_output_nyquist_and_passes_the_band() -> None:
    f = design(5e-4, 200.0, 80.0, 60.0)
    assert f.factor == 10
    assert len(f.taps) % 2 == 1
    assert np.all(np.abs(f.response_db(np.linspace(0.0, 80.0, 50))) < 0.01)
    assert np.all(f.response_db(np.linspace(100.0, 1000.0, 200)) < -59.0)


def test_bad_rates_are_refused_by_name() -> None:
    with pytest.raises(ParamError, match="output_rate=300"):
        design(5e-4, 300.0, 80.0, 60.0)
    with pytest.raises(ParamError, match="bandwidth=120"):
        design(5e-4, 200.0, 120.0, 60.0)


def test_static_load_is_read_exactly_and_stamped_with_the_delay() -> None:
    p = params()
    n = 4000
    x = np.full(n, 0.12)
    bal, outs = run(p, np.full(n, 0.3), np.full(n, 0.3), x)
    assert outs and all(o.valid for o in outs)
    assert max(abs(o.force - 0.3) for o in outs) < 1e-12
    assert all(o.sample % 10 == 0 for o in outs)
    o = outs[-1]
    assert o.t_ref == pytest.approx((o.sample - bal.delay_samples) * 5e-4)


def test_skipped_samples_are_bridged_with_little_error() -> None:
    # Every other sample lost (a real-time estimator on a loaded machine) of a 20 Hz
    # load: the readings stay within 0.1 % of those from every sample, and the readings
    # of the lost output instants (the odd ones never arrive) are there too.
    p = params()
    t = np.arange(8000) * 5e-4
    f = 0.3 * np.sin(2 * math.pi * 20.0 * t)
    x = np.full_like(t, 0.12)
    _b, full = run(p, f, f, x)
    bal = Balance(p)
    half = [o for k in range(1, 8000, 2) for o in bal.push(k, f[k], f[k], 0.12, True)]
    assert half and all(o.valid for o in half)
    ref = {o.sample: o.force for o in full}
    assert max(abs(o.force - ref[o.sample]) for o in half) < 1e-3 * 0.3
    assert [o.sample for o in half] == [s for s in ref if s > half[0].sample - 1]


def test_isolated_invalid_estimates_are_bridged_not_withheld() -> None:
    # One estimate in 20 invalid (the estimator held its state: a current came late): each
    # is bridged like a lost sample, so no reading is withheld and all stay accurate.
    p = params()
    t = np.arange(8000) * 5e-4
    f = 0.3 * np.sin(2 * math.pi * 20.0 * t)
    ok = np.arange(8000) % 20 != 7
    held = f.copy()
    held[~ok] = np.nan  # whatever an invalid estimate carries never enters the filter
    _b, full = run(p, f, f, np.full_like(t, 0.12))
    bal, outs = run(p, held, held, np.full_like(t, 0.12), ok)
    assert bal.withheld == 0 and bal.bad_samples == 400 and bal.long_gaps == 0
    assert [o.sample for o in outs] == [o.sample for o in full]
    assert max(abs(a.force - b.force) for a, b in zip(outs, full, strict=True)) < 1e-3 * 0.3


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_output_instant_is_published_or_counted_withheld(seed: int) -> None:
    # Random loss, invalid runs short and long, out-of-gap spells: each output instant after
    # the first full span gives exactly one reading, published or withheld, never none.
    rng = np.random.default_rng(seed)
    p = params()
    bal = Balance(p)
    n_samples, got = 20000, []
    drop = rng.random(n_samples) < 0.2
    for start in rng.integers(0, n_samples, 30):  # some lost runs past max_bridge
        drop[start : start + rng.integers(5, 400)] = True
    invalid = rng.random(n_samples) < 0.05
    for start in rng.integers(0, n_samples, 10):
        invalid[start : start + rng.integers(1, 60)] = True
    x = np.where((np.arange(n_samples) // 3000) % 4 == 3, 0.5, 0.12)  # out of the gap
    for k in np.flatnonzero(~drop):
        got += bal.push(int(k), 0.2, 0.2, float(x[k]), not invalid[k])
    last = int(np.flatnonzero(~drop)[-1])
    first_full = bal.n - 1 + int(np.flatnonzero(~drop)[0])
    due = [k for k in range(first_full, last + 1) if k % bal.filter.factor == 0]
    assert bal.outputs + bal.withheld == len(due)
    assert bal.outputs > 0 and bal.withheld > 0
    assert [o.sample for o in got] == sorted({o.sample for o in got})  # in order, once each
    assert set(o.sample for o in got) <= set(due)
    assert all(o.force == pytest.approx(0.2) for o in got if o.valid)


def test_inverse_method_removes_the_inertial_force() -> None:
    # A rod oscillating at 5 Hz under F_em = m x'' with no load: the reading is 0.
    p = params()
    m = float(p["mass"])
    t = np.arange(6000) * 5e-4
    w = 2 * math.pi * 5.0
    x = 0.12 + 1e-3 * np.sin(w * t)
    em = -m * 1e-3 * w * w * np.sin(w * t)
    _bal, outs = run(p, np.zeros_like(t), em, x)
    assert max(abs(o.force) for o in outs) < 1e-3 * m * w * w * 1e-3


def test_repeats_gaps_and_invalid_samples_are_counted_and_withheld() -> None:
    bal = Balance(params())
    for k in range(800):
        bal.push(k, 0.1, 0.1, 0.12, True)
    assert bal.push(799, 0.1, 0.1, 0.12, True) == []  # repeat
    assert bal.push(10, 0.1, 0.1, 0.12, True) == []  # back in time
    assert bal.dropped == 2
    bal.push(805, 0.1, 0.1, 0.12, True)  # 5 samples lost: bridged
    assert bal.gap_samples == 5 and bal.long_gaps == 0
    (o,) = bal.push(810, 0.1, 0.1, 0.12, True)
    assert o.valid and o.sample == 810
    outs = bal.push(850, 0.1, 0.1, 0.12, True)  # 39 lost (19.5 ms): too long
    assert bal.long_gaps == 1 and bal.gap_samples == 5 + 4 + 39
    assert [o.sample for o in outs] == [820, 830, 840, 850] and not any(o.valid for o in outs)
    (o,) = bal.push(860, 0.1, 0.1, 0.12, True)
    assert not o.valid  # the gap is still in its span
    # A long run of invalid estimates: held for max_bridge, then bad, sample by sample.
    outs = [o for k in range(861, 955) for o in bal.push(k, math.nan, math.nan, 0.12, False)]
    assert bal.bad_samples == 94 and bal.long_gaps == 2
    assert [o.sample for o in outs] == list(range(870, 955, 10)) and not any(o.valid for o in outs)
    assert math.isfinite(bal.last[0])  # NaN never entered the filter
    # Out of the gap: withheld too.
    outs = [o for k in range(955, 1055) for o in bal.push(k, 0.1, 0.1, 0.5, True)]
    assert outs and not any(o.valid for o in outs) and not bal.in_gap


def test_accuracy_static_and_in_band_on_the_square_load_leso() -> None:
    values = settings("paper-sim", "square", "leso")
    res = simulate(values, 4.0)
    acc = load_accuracy(values, res, balance_values(values))
    # Measured (README, "The balance"): static 0.006 %, in-band rms 1.6 % of full scale.
    assert acc["static_pct"] < 0.2
    assert acc["rms_band_pct"] < 3.0
    assert acc["readings"] > 600


def square(t: np.ndarray) -> np.ndarray:
    """The square scenario's load: 0.3 N on 1 s, off 1 s, from 1 s."""
    return np.where((t >= 1.0) & ((t - 1.0) // 1.0 % 2 == 0), 0.3, 0.0)


def test_noise_is_the_residual_after_the_load_not_the_squares_step() -> None:
    """Issue 25: noise_pct_fs was the std of the last second of readings, so a second
    holding one of the square's 0.3 N steps read 14-25x the noise (21 % of full scale
    against 1.5 %). On the residual after each segment's load it reads the noise the
    filter passes, sigma * ||h||, in every second, with a step in it or not."""
    p = params()
    bal = Balance(p)
    n, dt, sigma = 12000, 5e-4, 0.02
    f = square(np.arange(n) * dt) + sigma * np.random.default_rng(3).standard_normal(n)
    expected = sigma * float(np.sqrt(np.sum(bal.filter.taps**2)))
    ratios = []
    for k in range(n):
        bal.push(k, f[k], f[k], 0.12, True)
        if k >= 3000 and k % 20 == 0:  # every 10 ms from 1.5 s, a step in most seconds
            ratios.append(bal.noise_std() / expected)
    assert 0.75 < min(ratios) and max(ratios) < 1.25, (min(ratios), max(ratios))
    assert bal.noise_std() == pytest.approx(expected, rel=0.25)
    assert math.isnan(Balance(p).noise_std())  # no readings: not known, never 0


def test_accuracy_reports_the_noise_on_the_residual_after_the_true_load() -> None:
    """The closed loop on the square load (TD in the paper's DFCF): the residual's noise
    and the balance's own figure agree within 30 %, both far below the 0.3 N step
    (measured: 1.8 % against 1.6-1.9 % of full scale at 1 Hz; the std of the last
    second, which the node reported before, 21 %)."""
    values = settings("paper-sim", "square", "dfcf")
    res = simulate(values, 4.0)
    acc = load_accuracy(values, res, balance_values(values))
    noise, own = float(acc["noise_pct"]), float(acc["reported_noise_pct"])
    assert 0.5 < noise < 4.0, acc
    assert own == pytest.approx(noise, rel=0.3), acc


def test_sine_gain_within_3db_in_the_pass_band_and_cut_above() -> None:
    values = settings("paper-sim", "none", "leso")
    bal_p = balance_values(values, {"output_rate": 500.0, "bandwidth": 100.0})
    assert abs(sine_gain(values, bal_p, 20.0)) < 0.5
    assert sine_gain(values, bal_p, 240.0) < -20.0
