"""The oracle (msbs/control/oracle.py): the true disturbance one sample late, never worse
than the PID; its ratios in `msbs sim --json` are tests/msbs_bringup/test_oracle_cli.py."""

import pytest

from msbs.loop.simulator import settings, simulate
from msbs.loop.stability import spectral_radius

CASES = [("paper-sim", "square"), ("paper-sim", "random"), ("rig", "step"), ("paper-sim", "aero")]


@pytest.mark.parametrize("preset,scenario", CASES)
def test_oracle_is_never_worse_than_pid(preset: str, scenario: str) -> None:
    swing = {}
    for c in ("pid", "oracle"):
        res = simulate(settings(preset, scenario, c), 3.0)
        assert res.held_in_gap and res.spectral_radius < 1.0
        swing[c] = res.metrics()["swing_mm"]
    assert swing["oracle"] < swing["pid"]


def test_oracle_gets_the_true_disturbance_one_sample_late() -> None:
    res = simulate(settings("paper-sim", "random", "oracle"), 1.5)
    # f_hat[k] is what sample k gave; the controller uses it at step k+1.
    assert res.f_hat == res.f_d
    assert any(f != 0.0 for f in res.f_d[2000:])
    # The metric pairs the estimate from sample k with f_d(k), so the oracle's error is 0.
    assert res.metrics()["estimate_error_rms_N"] == 0.0
    assert spectral_radius(settings("paper-sim", "random", "oracle")) < 1.0
