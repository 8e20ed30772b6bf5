"""The balance's anti-alias FIR (msbs.balance.model.design: Kaiser window, Kaiser's order
formula) designed with numpy alone, bit for bit scipy.signal's.

Why: importing scipy.signal costs about 1.4 s of CPU here (its array-API decorators parse
every docstring at import), more than the whole 10 s run of the 6-DOF loop, and the 6-DOF
balance of `msbs sim --dof 6` needs only three of its functions on one low-pass: the
order and beta (`kaiserord`, Kaiser's formula as in Oppenheim and Schafer), the windowed
sinc (`firwin` for one low-pass band, scaled to unit gain at DC) and the response on a
frequency grid (`freqz` with an array of frequencies: Horner's rule in z^-1). Each step
below is scipy 1.17's arithmetic in scipy's order on the same numpy operations, so the
taps and the response are the same doubles (tests/msbs/test_balance_fir.py compares them
with scipy.signal's over a grid of designs). The Kaiser window's Bessel I0 is numpy's
``np.i0``: the same Cephes Chebyshev series as ``scipy.special.i0``, bit for bit on 1.1
million points here (tests/msbs/test_balance_fir.py), and importing scipy.special would
cost 0.45 s of every `msbs sim --dof 6` (its array-API layer imports numpy.f2py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from msbs.balance.model import AntiAlias, rates
from msbs.params import ParamError

__all__ = ["NumpyAntiAlias", "design", "firwin_lowpass", "freqz_gain", "kaiserord"]


def kaiserord(ripple: float, width: float) -> tuple[int, float]:
    """(number of taps, Kaiser beta) for `ripple` dB of attenuation and a transition
    `width` in units of the Nyquist frequency (scipy.signal.kaiserord)."""
    a = abs(ripple)
    if a < 8:
        raise ParamError(f"stopband_db={a:g} is too small for Kaiser's formula (at least 8 dB)")
    if a > 50:
        beta = 0.1102 * (a - 8.7)
    elif a > 21:
        beta = 0.5842 * (a - 21) ** 0.4 + 0.07886 * (a - 21)
    else:
        beta = 0.0
    numtaps = (a - 7.95) / 2.285 / (np.pi * width) + 1
    return math.ceil(numtaps), beta


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(pi x) / (pi x), eps in place of 0 (scipy's array-API sinc)."""
    y = np.pi * np.where(x.astype(bool), x, np.asarray(np.finfo(x.dtype).eps, dtype=x.dtype))
    out: np.ndarray = np.sin(y) / y
    return out


def firwin_lowpass(numtaps: int, cutoff: float, beta: float, fs: float) -> np.ndarray:
    """The Kaiser-windowed low-pass to `cutoff` [Hz] at `fs`, unit gain at DC
    (scipy.signal.firwin(numtaps, cutoff, window=("kaiser", beta), fs=fs))."""
    c = np.asarray(cutoff, dtype=np.float64).reshape(1) / float(0.5 * float(fs))
    if not 0.0 < c[0] < 1.0:
        raise ParamError(f"the FIR's cutoff {cutoff:g} Hz must lie in (0, {fs / 2.0:g}) Hz")
    band = np.concatenate((np.zeros(1), c, np.ones(0))).reshape(-1, 2)
    alpha = 0.5 * (numtaps - 1)
    m = np.arange(0, numtaps, dtype=c.dtype) - alpha
    left, right = band[0, 0], band[0, 1]
    h: np.ndarray = 0 + right * _sinc(right * m)  # scipy's sum starts from 0: -0.0 -> 0.0
    h -= left * _sinc(left * m)
    h *= _kaiser(numtaps, beta)
    s = np.sum(h * np.cos(np.pi * m * 0.0))  # the pass band starts at 0: scale at DC
    h /= s
    return h


def _kaiser(n_taps: int, beta: float) -> np.ndarray:
    """The symmetric Kaiser window (scipy.signal.windows.kaiser(n_taps, beta))."""
    if n_taps <= 1:
        return np.ones(n_taps, dtype=np.float64)
    n = np.arange(0, n_taps, dtype=np.float64)
    alpha = (n_taps - 1) / 2.0
    w: np.ndarray = np.i0(beta * np.sqrt(1 - ((n - alpha) / alpha) ** 2.0)) / np.i0(
        np.asarray(beta, dtype=np.float64)
    )
    return w


def freqz_gain(taps: np.ndarray, f_hz: np.ndarray, fs: float) -> np.ndarray:
    """|H(f)| of the FIR `taps` at the frequencies `f_hz` [Hz] (scipy.signal.freqz(taps,
    worN=f_hz, fs=fs)'s h, its magnitude)."""
    b = np.atleast_1d(np.asarray(taps, dtype=np.float64))
    w = 2 * math.pi * np.atleast_1d(np.asarray(f_hz, dtype=np.float64)) / fs
    z = np.exp(-1j * w)
    acc = np.full(z.shape, b[-1], dtype=z.dtype)
    for i in range(2, b.shape[0] + 1):
        acc = b[-i] + acc * z
    h = acc / np.full(z.shape, 1.0, dtype=z.dtype)  # the denominator a = 1, as scipy's
    out: np.ndarray = np.abs(h)
    return out


@dataclass(frozen=True)
class NumpyAntiAlias(AntiAlias):
    """msbs.balance.model.AntiAlias whose response is freqz_gain's (no scipy.signal)."""

    def response_db(self, f_hz: np.ndarray | float) -> np.ndarray:
        """Gain of the FIR at `f_hz` [dB]."""
        g = freqz_gain(self.taps, np.asarray(f_hz, dtype=float), self.fs)
        db: np.ndarray = 20.0 * np.log10(np.maximum(g, 1e-300))
        return db

    @cached_property
    def _minus_3db_hz(self) -> float:
        f = np.linspace(0.0, self.fs / 2.0, 20001)
        below = np.flatnonzero(self.response_db(f) < -3.0103)
        return float(f[below[0]]) if below.size else self.fs / 2.0


def design(
    control_period: float, output_rate: float, bandwidth: float, stopband_db: float
) -> NumpyAntiAlias:
    """msbs.balance.model.design (the same checks, messages and taps) without scipy.signal."""
    fs, factor, stop = rates(control_period, output_rate, bandwidth)
    numtaps, beta = kaiserord(stopband_db, (stop - bandwidth) / (fs / 2.0))
    numtaps |= 1  # odd: a whole-sample delay, so each output refers to one sample's time
    taps = firwin_lowpass(numtaps, (bandwidth + stop) / 2.0, beta, fs)
    return NumpyAntiAlias(fs, factor, np.asarray(taps, dtype=float), bandwidth)
