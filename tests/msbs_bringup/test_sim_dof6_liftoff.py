"""`msbs sim --dof 6 --scenario liftoff` on the command line: its JSON and text, the exit
code of a lost rod, a refused parameter (the lift itself: tests/msbs/test_sixdof_liftoff.py;
docs/model-6dof.md Section 18)."""

from __future__ import annotations

import json

import pytest

from msbs_bringup.cli import main
from msbs_report.verdict import EXIT_FAILED, EXIT_REFUSED


def test_liftoff_cli_json_and_text(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sim", "--dof", "6", "--scenario", "liftoff", "--preset", "rig", "--duration", "2"]
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "liftoff" and out["liftoff"]["lift_time_s"] == 1.0
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "lift-off:" in text and "rise_time_5pct_s" in text


def test_a_lost_rod_exits_3(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        ["sim", "--dof", "6", "--scenario", "liftoff", "--duration", "1.5", "--json",
         "--set", "load_z=step", "--set", "load_z_amplitude=8", "--set", "disturbance_start=1"]
    )  # fmt: skip
    assert code == EXIT_FAILED
    assert "lost the rod" in capsys.readouterr().err


def test_bad_lift_parameters_are_refused_by_name_on_the_command_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["sim", "--dof", "6", "--scenario", "liftoff", "--set", "support_notch=2"]
    assert main(argv) == EXIT_REFUSED
    assert "support_notch" in capsys.readouterr().err
