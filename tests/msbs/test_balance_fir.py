"""msbs.balance.fir designs the balance's FIR bit for bit as msbs.balance.model.design
(scipy.signal) does, and its response is scipy.signal.freqz's, over a grid of designs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from msbs.balance import fir, model
from msbs.params import ParamError

# (control period, output rate, bandwidth): the defaults, and rates and widths about them.
CASES = [
    (5e-4, 200.0, 80.0),
    (5e-4, 100.0, 10.0),
    (1e-3, 200.0, 95.0),
    (2.5e-4, 400.0, 0.1),
    (5e-4, 2000.0, 999.0),
    (1e-3, 1.0, 0.2),
]
STOPBANDS = (20.0, 21.0, 21.5, 40.0, 50.0, 50.5, 60.0, 120.0)


@pytest.mark.parametrize(("case", "stop_db"), list(itertools.product(CASES, STOPBANDS)))
def test_design_equals_scipys_bit_for_bit(case: tuple[float, float, float], stop_db: float) -> None:
    dt, rate, bw = case
    ours, theirs = fir.design(dt, rate, bw, stop_db), model.design(dt, rate, bw, stop_db)
    assert (ours.fs, ours.factor, ours.bandwidth) == (theirs.fs, theirs.factor, theirs.bandwidth)
    assert ours.taps.dtype == theirs.taps.dtype and ours.taps.shape == theirs.taps.shape
    assert ours.taps.tobytes() == theirs.taps.tobytes()


@pytest.mark.parametrize("case", CASES)
def test_response_equals_scipys_bit_for_bit(case: tuple[float, float, float]) -> None:
    dt, rate, bw = case
    ours, theirs = fir.design(dt, rate, bw, 60.0), model.design(dt, rate, bw, 60.0)
    f = np.linspace(0.0, ours.fs / 2.0, 2001)
    assert ours.response_db(f).tobytes() == theirs.response_db(f).tobytes()
    assert ours.response_db(bw).tobytes() == theirs.response_db(bw).tobytes()
    assert ours.minus_3db_hz() == theirs.minus_3db_hz()


def test_refusals_name_the_value() -> None:
    with pytest.raises(ParamError, match="output_rate=300 Hz must divide"):
        fir.design(5e-4, 300.0, 80.0, 60.0)
    with pytest.raises(ParamError, match="bandwidth=120 Hz must lie below"):
        fir.design(5e-4, 200.0, 120.0, 60.0)
    with pytest.raises(ParamError, match="stopband_db=5"):
        fir.kaiserord(5.0, 0.1)


def test_the_windows_i0_is_scipys_bit_for_bit() -> None:
    # The Kaiser window takes fir.i0 in place of scipy.special's (module docstring of
    # msbs.balance.fir): over the window's whole range of arguments, and past it, on every
    # machine (np.i0 is not, where the CPU has AVX-512: numpy's own exp).
    from scipy.special import i0

    wide = np.random.default_rng(7).random(10**5) * 700.0
    x = np.concatenate((np.linspace(0.0, 30.0, 300_001), wide, -wide[:100]))
    assert fir.i0(x).tobytes() == i0(x).tobytes()
    assert fir.i0(x[:-1].reshape(-1, 2)).shape == (x.size // 2, 2)
