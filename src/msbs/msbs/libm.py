"""exp and log elementwise by the C library (libm), for code that must give the same
doubles as scipy.special's Cephes functions on every machine.

numpy's own ``np.exp`` and ``np.log`` are SIMD kernels where the CPU has AVX-512 (numpy's
dispatch names it X86_V4); their last bit differs from the C library's at some points,
while Cephes, and so scipy.special, calls the C library. On a machine without AVX-512 both
give libm's doubles. Measured 2026-12-24 on an AVX-512 machine (numpy 2.4.6, scipy
1.17.1): ``msbs.sixdof.elliptic``'s K(m) on ``np.log`` differed from scipy.special.ellipk
at 241 of 10^6 uniform points, and ``np.i0`` from scipy.special.i0 at 14 788 of 400 001
points, where on the machine of the day before every point was equal. Through this module
both are equal again on both kinds of machine (tests/msbs/test_sixdof_elliptic.py and
tests/msbs/test_balance_fir.py). The rest of the loop still takes numpy's sin, cos and exp,
so `msbs sim --dof 6` is not the same double for double on both: its 10 s square run's
peak coil voltage was 27.08 V on the machine without AVX-512, 26.84 V here with numpy's
log and 27.47 V with this module's (here, between those two: the x swing equal to 12
digits, the yaw swing to 3). A peak of a noisy voltage moves with the last bits more than
the swings do.

The cost is Python's per-element call, about 0.1 us a point: the coil field evaluates its
elliptic integrals on tens of points per K node and the Kaiser window on its taps (at
most a few thousand), never inside a control period.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["exp", "log"]

FloatArray = NDArray[np.float64]


def _exp1(v: float) -> float:
    try:
        return math.exp(v)
    except OverflowError:  # C's exp gives inf (and sets ERANGE)
        return math.inf


def _log1(v: float) -> float:
    if v > 0.0:  # inf included
        return math.log(v)
    return -math.inf if v == 0.0 else math.nan  # C's log: -inf at 0, NaN below and at NaN


def _each(f: Callable[[float], float], x: ArrayLike) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    flat = np.fromiter(map(f, a.ravel().tolist()), dtype=np.float64, count=a.size)
    return flat.reshape(a.shape)


def exp(x: ArrayLike) -> FloatArray:
    """e^x of every element of `x` by the C library's exp (inf on overflow)."""
    return _each(_exp1, x)


def log(x: ArrayLike) -> FloatArray:
    """The natural log of every element of `x` by the C library's log (-inf at 0, NaN
    below 0 and at NaN)."""
    return _each(_log1, x)
