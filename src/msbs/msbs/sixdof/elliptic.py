"""Complete elliptic integrals K(m) and E(m) in numpy, for the coil field (msbs.sixdof.field).

The circular loop's off-axis field (docs/model-6dof.md, Section 3, Eqs. 6-7) needs

    K(m) = int_0^(pi/2) dt / sqrt(1 - m sin^2 t),   E(m) = int_0^(pi/2) sqrt(1 - m sin^2 t) dt

for the parameter 0 <= m < 1. Both are evaluated, as the Cephes library (S. L. Moshier,
public domain) does, in the complementary parameter x = 1 - m, which moves the logarithmic
singularity of K at m = 1 to x = 0:

    K = P_K(x) - log(x) Q_K(x),        E = P_E(x) - x log(x) Q_E(x)

with the polynomials of degree 10 (and 9 for Q_E) below: Cephes' published coefficients
(relative error below 2.5e-16 on [0, 1]), evaluated by Horner's rule in the same order.
``scipy.special.ellipk`` and ``ellipe`` evaluate these same expressions, with the C
library's log, so with msbs.libm's log the two agree bit for bit on every machine
(tests/msbs/test_sixdof_elliptic.py checks 10^6 points of each branch; numpy's own np.log
differs in the last bit at some points where the CPU has AVX-512). Why not import them
from scipy: ``import scipy.special`` costs 0.26 s of every `msbs sim --dof 6` (its
array-API layer imports numpy.f2py), a quarter of the 10x-real-time budget of a 10 s run,
for two polynomials.

Edges, as Cephes gives them: for x below the machine epsilon K takes its asymptote
log(4) - log(x) / 2 (K(1) = inf); E(1) = 1. Outside 0 <= m <= 1 both are NaN (scipy
transforms m < 0 to a finite value; the field's m = 4 a rho / alpha^2 is never there).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msbs import libm

__all__ = ["ellipe", "ellipk"]

FloatArray = NDArray[np.float64]

# P_K, Q_K: K(1 - x) = P_K(x) - log(x) Q_K(x), highest power first (Cephes ellpk.c).
_PK = (
    1.37982864606273237150e-4,
    2.28025724005875567385e-3,
    7.97404013220415179367e-3,
    9.85821379021226008714e-3,
    6.87489687449949877925e-3,
    6.18901033637687613229e-3,
    8.79078273952743772254e-3,
    1.49380448916805252718e-2,
    3.08851465246711995998e-2,
    9.65735902811690126535e-2,
    1.38629436111989062502e0,
)
_QK = (
    2.94078955048598507511e-5,
    9.14184723865917226571e-4,
    5.94058303753167793257e-3,
    1.54850516649762399335e-2,
    2.39089602715924892727e-2,
    3.01204715227604046988e-2,
    3.73774314173823228969e-2,
    4.88280347570998239232e-2,
    7.03124996963957469739e-2,
    1.24999999999870820058e-1,
    4.99999999999999999821e-1,
)
# P_E, Q_E: E(1 - x) = P_E(x) - x log(x) Q_E(x) (Cephes ellpe.c).
_PE = (
    1.53552577301013293365e-4,
    2.50888492163602060990e-3,
    8.68786816565889628429e-3,
    1.07350949056076193403e-2,
    7.77395492516787092951e-3,
    7.58395289413514708519e-3,
    1.15688436810574127319e-2,
    2.18317996015557253103e-2,
    5.68051945617860553470e-2,
    4.43147180560990850618e-1,
    1.00000000000000000299e0,
)
_QE = (
    3.27954898576485872656e-5,
    1.00962792679356715133e-3,
    6.50609489976927491433e-3,
    1.68862163993311317300e-2,
    2.61769742454493659583e-2,
    3.34833904888224918614e-2,
    4.27180926518931511717e-2,
    5.85936634471101055642e-2,
    9.37499997197644278445e-2,
    2.49999999999888314361e-1,
)
_LOG4 = 1.3862943611198906188
# Cephes' MACHEP: 2^-53, below which K takes its asymptote.
_MACHEP = 1.11022302462515654042e-16


def _horner(x: FloatArray, coef: tuple[float, ...]) -> FloatArray:
    """sum(coef[i] x^(n - i)), evaluated as Cephes' polevl (same operations, same order)."""
    acc = np.full_like(x, coef[0])
    for c in coef[1:]:
        acc = acc * x + c
    return acc


def _complement(m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(x = 1 - m, x with the points outside 0 < x <= 1 moved to 1): log and the
    polynomials then never see a zero or a negative (their values there are replaced)."""
    x = 1.0 - np.asarray(m, dtype=np.float64)
    inside = (x > 0.0) & (x <= 1.0)
    return x, x if bool(inside.all()) else np.where(inside, x, 1.0)


def ellipk(m: ArrayLike) -> FloatArray:
    """K(m), the complete elliptic integral of the first kind of parameter `m` (module
    docstring); on 0 <= m <= 1 the same values, bit for bit, as ``scipy.special.ellipk``."""
    x, xs = _complement(m)
    out: FloatArray = _horner(xs, _PK) - libm.log(xs) * _horner(xs, _QK)
    if bool((x > _MACHEP).all()) and bool((x <= 1.0).all()):
        return out
    tiny = (x > 0.0) & (x <= _MACHEP)
    if tiny.any():
        out = np.where(tiny, _LOG4 - 0.5 * libm.log(np.where(tiny, x, 1.0)), out)
    out = np.where(x == 0.0, np.inf, out)
    return np.where((x < 0.0) | (x > 1.0) | np.isnan(x), np.nan, out)


def ellipe(m: ArrayLike) -> FloatArray:
    """E(m), the complete elliptic integral of the second kind of parameter `m` (module
    docstring); on 0 <= m <= 1 the same values, bit for bit, as ``scipy.special.ellipe``."""
    x, xs = _complement(m)
    out: FloatArray = _horner(xs, _PE) - libm.log(xs) * (xs * _horner(xs, _QE))
    if bool((x > 0.0).all()) and bool((x <= 1.0).all()):
        return out
    out = np.where(x == 0.0, 1.0, out)
    return np.where((x < 0.0) | (x > 1.0) | np.isnan(x), np.nan, out)
