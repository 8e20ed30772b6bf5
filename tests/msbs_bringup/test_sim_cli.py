"""`msbs sim`: JSON fields, sweeps and refusal of bad --set values."""

import json

import pytest

from msbs_bringup.cli import main


def test_json_has_the_documented_fields(capsys: pytest.CaptureFixture) -> None:
    assert (
        main(["sim", "--scenario", "square", "--controller", "pid", "--duration", "2", "--json"])
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    for key in (
        "swing_mm",
        "max_dev_mm",
        "rms_dev_mm",
        "estimate_error_rms_N",
        "voltage_rms_V",
        "voltage_peak_V",
        "saturated_fraction",
        "voltage_rms_above_50Hz_V",
        "small_signal_stable",
        "held_in_gap",
        "sim_s",
        "wall_s",
    ):
        assert key in out
    assert out["estimate_error_rms_N"] is None and out["held_in_gap"] is True
    assert out["sim_s"] == pytest.approx(2.0)


def test_sweep_prints_one_row_per_value(capsys: pytest.CaptureFixture) -> None:
    assert main(["sim", "--sweep", "k_m=0,90", "--duration", "2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["k_m"] for r in rows] == ["0", "90"]
    assert rows[1]["swing_mm"] < rows[0]["swing_mm"]


@pytest.mark.parametrize(
    "bad,words",
    [
        ("k_p=-5", ["k_p", "[0, 100000]"]),
        ("k_m=abc", ["k_m", "[0, 1000]"]),
        ("nope=1", ["nope", "known"]),
        ("compensation=magic", ["compensation", "voltage"]),
        ("k_d", ["name=value"]),
    ],
)
def test_bad_set_exits_non_zero_naming_the_parameter(
    bad: str, words: list, capsys: pytest.CaptureFixture
) -> None:
    assert main(["sim", "--duration", "1", "--set", bad]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


def test_seed_changes_the_noise(capsys: pytest.CaptureFixture) -> None:
    outs = []
    for seed in ("1", "2"):
        main(["sim", "--scenario", "random", "--duration", "2", "--json", "--seed", seed])
        outs.append(json.loads(capsys.readouterr().out)["swing_mm"])
    assert outs[0] != outs[1]


def test_a_lost_rod_exits_3_naming_it(capsys: pytest.CaptureFixture) -> None:
    # k_p = 0: no stiffness against the coil's negative one; the rod leaves the gap.
    # (Before: printed held_in_gap False and exited 0.)
    args = ["sim", "--scenario", "square", "--controller", "pid", "--duration", "2"]
    assert main([*args, "--set", "k_p=0", "--json"]) == 3
    out, err = capsys.readouterr()
    assert json.loads(out)["held_in_gap"] is False
    assert "FAILED: the rod left the coil gap" in err
    assert "unstable at the target" in err
    assert main(args) == 0
    # A sweep explores: it names its lost rows and exits 0.
    assert main([*args, "--sweep", "k_p=0,200"]) == 0
    assert "1 of 2 runs failed: k_p=0: the rod left the coil gap" in capsys.readouterr().err
