"""msbs.libm: exp and log elementwise by the C library, as Cephes (scipy.special) calls
them, with C's values at the edges."""

from __future__ import annotations

import math

import numpy as np

from msbs import libm


def test_each_element_is_the_c_librarys() -> None:
    x = np.random.default_rng(3).random(20_000) * 1400.0 - 700.0
    assert libm.exp(x).tolist() == [math.exp(v) for v in x.tolist()]
    pos = np.abs(x) + 1e-300
    assert libm.log(pos).tolist() == [math.log(v) for v in pos.tolist()]


def test_shapes_and_scalars_are_kept() -> None:
    assert libm.exp(np.zeros((3, 4))).shape == (3, 4)
    assert libm.log(1.0).shape == () and float(libm.log(1.0)) == 0.0
    assert libm.exp([]).shape == (0,)


def test_the_edges_are_cs() -> None:
    assert libm.log([0.0, -0.0]).tolist() == [-math.inf, -math.inf]
    assert np.isnan(libm.log([-1.0, math.nan, -math.inf])).all()
    assert libm.log([math.inf]).tolist() == [math.inf]
    assert libm.exp([1000.0, -1000.0, math.inf, -math.inf]).tolist() == [
        math.inf,
        0.0,
        math.inf,
        0.0,
    ]
    assert np.isnan(libm.exp([math.nan])).all()
