"""The oracle (msbs/control/oracle.py): the true disturbance one sample late, and the
ratios against it in `msbs sim --json`."""

import json

import pytest

from msbs.loop.simulator import settings, simulate
from msbs.loop.stability import spectral_radius
from msbs_bringup.cli import main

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


def test_sim_json_reports_the_ratio_to_the_oracle(capsys: pytest.CaptureFixture) -> None:
    assert (
        main(["sim", "--scenario", "square", "--controller", "pid", "--duration", "2", "--json"])
        == 0
    )
    pid = json.loads(capsys.readouterr().out)
    assert (
        main(["sim", "--scenario", "square", "--controller", "oracle", "--duration", "2", "--json"])
        == 0
    )
    oracle = json.loads(capsys.readouterr().out)
    assert oracle["swing_vs_oracle"] == 1.0
    assert pid["oracle_swing_mm"] == oracle["swing_mm"]
    assert pid["swing_vs_oracle"] == pytest.approx(pid["swing_mm"] / oracle["swing_mm"])
    assert pid["swing_vs_oracle"] > 1.0


def test_the_graph_refuses_the_oracle(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--controller", "oracle", "--dry-run"])
    assert exc.value.code == 2
    assert "oracle" in capsys.readouterr().err
