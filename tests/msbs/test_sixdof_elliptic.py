"""msbs.sixdof.elliptic gives K(m) and E(m) bit for bit as scipy.special does on 0 <= m <= 1,
including Cephes' edges (K's asymptote near m = 1, K(1) = inf, E(1) = 1); NaN outside; and
the coil field no longer imports scipy.special."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import special

from msbs.sixdof import elliptic

_RNG = np.random.default_rng(20261224)
# Uniform m, m crowded at 0 and at 1 (the log branch's steep end), and the field's own range.
SAMPLES = {
    "uniform": _RNG.random(1_000_000),
    "near 0": _RNG.random(200_000) ** 8,
    "near 1": 1.0 - _RNG.random(200_000) ** 8 * (1.0 - 1e-15),
    "tiny x": 1.0 - _RNG.random(1000) * 1e-16,
}


@pytest.mark.parametrize("name", list(SAMPLES))
def test_k_and_e_equal_scipys_bit_for_bit(name: str) -> None:
    m = SAMPLES[name]
    k, e = elliptic.ellipk(m), elliptic.ellipe(m)
    k_ref, e_ref = special.ellipk(m), special.ellipe(m)
    assert np.array_equal(k, k_ref), f"{name}: K differs at {np.count_nonzero(k != k_ref)} points"
    assert np.array_equal(e, e_ref), f"{name}: E differs at {np.count_nonzero(e != e_ref)} points"


def test_the_edges_are_cephes() -> None:
    m = np.array([0.0, 1.0, 1.0 - 2.0**-60, 0.5])
    assert np.array_equal(elliptic.ellipk(m), special.ellipk(m))
    assert elliptic.ellipk(1.0) == np.inf
    assert elliptic.ellipe(1.0) == 1.0
    assert elliptic.ellipk(0.0) == pytest.approx(np.pi / 2, rel=1e-15)
    assert elliptic.ellipe(0.0) == pytest.approx(np.pi / 2, rel=1e-15)


@pytest.mark.parametrize("m", [-0.5, 1.5, np.nan])
def test_outside_zero_to_one_is_nan(m: float) -> None:
    assert np.isnan(elliptic.ellipk(np.array([m, 0.3]))[0])
    assert np.isnan(elliptic.ellipe(np.array([m, 0.3]))[0])
    assert elliptic.ellipk(np.array([m, 0.3]))[1] == special.ellipk(0.3)


def test_a_scalar_gives_a_scalar() -> None:
    assert float(elliptic.ellipk(0.3)) == float(special.ellipk(0.3))
    assert np.shape(elliptic.ellipe(0.3)) == ()


def test_a_6dof_run_and_its_balance_do_not_import_scipy() -> None:
    # The reason the module exists: importing scipy.special cost 0.45 s of every
    # `msbs sim --dof 6`, against 1 s for a 10 s run at 10x real time.
    code = (
        "import sys\n"
        "from msbs.sixdof.simulator import settings_6dof, simulate_6dof\n"
        "from msbs.analysis import sixdof_balance_accuracy as a\n"
        "res = simulate_6dof(settings_6dof('paper-sim', 'square', 'dfcf', {}), 0.05)\n"
        "a.accuracy(res.settings, res)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
