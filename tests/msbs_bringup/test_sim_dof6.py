"""`msbs sim --dof 6` (msbs_bringup.sim_dof6): the JSON keeps `msbs sim`'s top-level keys
for x and adds `axes` and `condition_number_max`, its x swing is the library's
simulate_6dof, a lost rod exits non-zero naming it (lift-off: tests/msbs/test_sixdof_liftoff.py),
and `--dof 1` is today's `msbs sim`."""

from __future__ import annotations

import json

import pytest

from msbs.sixdof.simulator import settings_6dof, simulate_6dof
from msbs_bringup.cli import main
from msbs_report.verdict import EXIT_FAILED, EXIT_REFUSED

AXES = ("x", "y", "z", "pitch", "yaw")


def _sim(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict, str]:
    code = main(["sim", "--dof", "6", *argv, "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out), out.err


def test_json_keeps_the_x_keys_and_adds_every_axis(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _sim(capsys, "--scenario", "square", "--duration", "2")
    assert code == 0
    # Today's top-level keys of `msbs sim --json` (a one-axis run prints them).
    assert main(["sim", "--scenario", "square", "--duration", "1.5", "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    missing = set(one) - set(out)
    assert not missing, missing
    assert out["dof"] == 6 and out["sim_s"] == pytest.approx(2.0)
    assert out["held_in_gap"] is True and out["lost"] is None
    assert out["swing_vs_oracle"] is None  # no oracle in 6 DOF
    assert set(out["axes"]) == set(AXES)
    for name in AXES:
        e = out["axes"][name]
        unit = "mm" if name in ("x", "y", "z") else "mrad"
        for key in (f"swing_{unit}", f"rms_dev_{unit}", "held_in_gap", "voltage_rms_V"):
            assert key in e, (name, key)
        assert e["saturated_fraction"] == 0.0 and e["held_in_gap"] is True
        assert e[f"swing_{unit}"] > 0.0
    assert 1.0 <= out["condition_number_max"] < 10.0
    assert out["small_signal_stable"] is True and out["stability_check"] is None


def test_x_swing_is_the_librarys(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _sim(capsys, "--scenario", "y-step", "--duration", "2", "--seed", "3")
    assert code == 0
    over = {"sensor_seed": 3, "disturbance_seed": 3}
    lib = simulate_6dof(settings_6dof("paper-sim", "y-step", "dfcf", over), 2.0).metrics()
    axes = lib["axes"]
    assert isinstance(axes, dict)
    # The same run, number for number (JSON carries floats exactly).
    assert out["swing_mm"] == lib["swing_mm"] == axes["x"]["swing_mm"]
    assert out["axes"]["x"]["swing_mm"] == lib["swing_mm"]
    assert out["axes"]["y"]["swing_mm"] == axes["y"]["swing_mm"]
    assert out["condition_number_max"] == lib["condition_number_max"]


def test_a_lost_rod_exits_non_zero_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    # 8 N down on a 0.7 N rod: beyond the z coils' authority at the allocation's limits.
    code, out, err = _sim(
        capsys, "--scenario", "hover", "--duration", "2", "--set", "load_z=step",
        "--set", "load_z_amplitude=-8",
    )  # fmt: skip
    assert code == EXIT_FAILED
    assert out["held_in_gap"] is False and out["sim_s"] < 2.0
    assert "lost the rod" in err and "lateral stop" in err and out["lost"] in err


@pytest.mark.parametrize(
    "argv,words",
    [
        (["--scenario", "random"], ["one-axis load", "hover"]),
        (["--controller", "leso"], ["controller='leso'", "dfcf"]),
        (["--sweep", "k_m=0,90"], ["--sweep", "--dof 6"]),
        (["--set", "lateral_k_p=-1"], ["lateral_k_p"]),
    ],
)
def test_refusals_exit_2_naming_what(
    argv: list[str], words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "--dof", "6", "--duration", "1", *argv]) == EXIT_REFUSED
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)


def test_dof_1_is_the_one_axis_sim(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sim", "--scenario", "square", "--duration", "1.5", "--json"]
    assert main(argv) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*argv, "--dof", "1"]) == 0
    one = json.loads(capsys.readouterr().out)
    plain.pop("wall_s")
    one.pop("wall_s")
    assert one == plain and "axes" not in one
    # A 6-DOF scenario is not a one-axis load.
    assert main(["sim", "--scenario", "hover", "--duration", "1"]) == EXIT_REFUSED
    assert "hover" in capsys.readouterr().err


def test_table_output_has_a_row_per_axis(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--dof", "6", "--scenario", "pitch-step", "--duration", "1.5"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("msbs sim: 6 DOF, preset paper-sim, scenario pitch-step")
    rows = [w[0] for w in (line.split() for line in text.splitlines()) if w and w[0] in AXES]
    assert rows == list(AXES)
    assert "condition_number_max" in text
