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
with scipy.signal's over a grid of designs). The Kaiser window's Bessel I0 is `i0` below:
Cephes' Chebyshev series, as ``scipy.special.i0`` (and ``np.i0``) evaluate it, on the C
library's exp (msbs.libm), so bit for bit scipy's on every machine (1.1 million points in
tests/msbs/test_balance_fir.py; ``np.i0`` on numpy's exp differed in the last bit on a
machine with AVX-512); importing scipy.special would cost 0.45 s of every `msbs sim --dof
6` (its array-API layer imports numpy.f2py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from msbs import libm
from msbs.balance.model import AntiAlias, rates
from msbs.params import ParamError

__all__ = ["NumpyAntiAlias", "design", "firwin_lowpass", "freqz_gain", "i0", "kaiserord"]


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
    w: np.ndarray = i0(beta * np.sqrt(1 - ((n - alpha) / alpha) ** 2.0)) / i0(
        np.asarray(beta, dtype=np.float64)
    )
    return w


# Cephes' Chebyshev coefficients of exp(-x) I0(x) on [0, 8] and of exp(-x) sqrt(x) I0(x)
# on (8, inf) in 32/x - 2 (S. L. Moshier, public domain; numpy's np.i0 has the same).
_I0A = (
    -4.4153416464793395e-18,
    3.3307945188222384e-17,
    -2.431279846547955e-16,
    1.715391285555133e-15,
    -1.1685332877993451e-14,
    7.676185498604936e-14,
    -4.856446783111929e-13,
    2.95505266312964e-12,
    -1.726826291441556e-11,
    9.675809035373237e-11,
    -5.189795601635263e-10,
    2.6598237246823866e-09,
    -1.300025009986248e-08,
    6.046995022541919e-08,
    -2.670793853940612e-07,
    1.1173875391201037e-06,
    -4.4167383584587505e-06,
    1.6448448070728896e-05,
    -5.754195010082104e-05,
    0.00018850288509584165,
    -0.0005763755745385824,
    0.0016394756169413357,
    -0.004324309995050576,
    0.010546460394594998,
    -0.02373741480589947,
    0.04930528423967071,
    -0.09490109704804764,
    0.17162090152220877,
    -0.3046826723431984,
    0.6767952744094761,
)
_I0B = (
    -7.233180487874754e-18,
    -4.830504485944182e-18,
    4.46562142029676e-17,
    3.461222867697461e-17,
    -2.8276239805165836e-16,
    -3.425485619677219e-16,
    1.7725601330565263e-15,
    3.8116806693526224e-15,
    -9.554846698828307e-15,
    -4.150569347287222e-14,
    1.54008621752141e-14,
    3.8527783827421426e-13,
    7.180124451383666e-13,
    -1.7941785315068062e-12,
    -1.3215811840447713e-11,
    -3.1499165279632416e-11,
    1.1889147107846439e-11,
    4.94060238822497e-10,
    3.3962320257083865e-09,
    2.266668990498178e-08,
    2.0489185894690638e-07,
    2.8913705208347567e-06,
    6.889758346916825e-05,
    0.0033691164782556943,
    0.8044904110141088,
)


def _chbevl(x: np.ndarray, coef: tuple[float, ...]) -> np.ndarray:
    """Cephes' chbevl: the Chebyshev series `coef` at `x` (same operations, same order)."""
    b0: np.ndarray = np.full_like(x, coef[0])
    b1: np.ndarray = np.zeros_like(x)
    b2 = b1
    for c in coef[1:]:
        b2 = b1
        b1 = b0
        b0 = x * b1 - b2 + c
    out: np.ndarray = 0.5 * (b0 - b2)
    return out


def i0(x: np.ndarray) -> np.ndarray:
    """The modified Bessel function I0 of every element of `x`: Cephes' i0, so
    scipy.special.i0's doubles on every machine (its exp is the C library's,
    msbs.libm; numpy's np.i0 has the same series on np.exp, which differs in the last
    bit where the CPU has AVX-512)."""
    a = np.abs(np.asarray(x, dtype=np.float64))
    out = np.empty_like(a)
    low = a <= 8.0
    lo, hi = a[low], a[~low]
    out[low] = libm.exp(lo) * _chbevl(lo / 2.0 - 2, _I0A)
    out[~low] = libm.exp(hi) * _chbevl(32.0 / hi - 2.0, _I0B) / np.sqrt(hi)
    return out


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
