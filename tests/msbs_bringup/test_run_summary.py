"""What `msbs run` says it ran (msbs_bringup.run_summary): a `--rig` run names the rig's
load, never the host's --scenario (issue 25, "Rough edges"). The whole path, a run on the
emulator, is tests/graph/test_run_rig.py."""

from __future__ import annotations

import argparse
from typing import Any

import pytest

from msbs_bringup import run_summary


def summary(**over: Any) -> dict[str, Any]:
    """A lockstep run's summary with only the keys print_summary needs."""
    s: dict[str, Any] = {
        "preset": "paper-sim",
        "scenario": "square",
        "controller": "dfcf",
        "planned_steps": 3000,
        "dt": 0.0005,
        "mode": "lockstep",
        "compose": "none",
        "steps": 3000,
        "complete": True,
        "held_in_gap": True,
        "nodes": {},
    }
    s.update(over)
    return s


def test_a_rig_run_names_the_rigs_load_not_the_hosts_scenario(
    capsys: pytest.CaptureFixture[str],
) -> None:
    rig = argparse.Namespace(rig="127.0.0.1:47100", scenario="step")
    assert run_summary.ran_scenario(rig) == run_summary.RIG_SCENARIO == "rig"
    assert run_summary.ran_scenario(argparse.Namespace(rig=None, scenario="step")) == "step"
    run_summary.print_summary(summary(scenario=run_summary.ran_scenario(rig), rig=rig.rig))
    ran = capsys.readouterr().out.splitlines()[0]
    assert "scenario rig (the rig's own load, set at the rig" in ran, ran
    assert "scenario step" not in ran and "(?)" not in ran, ran
    assert ran.endswith(", lockstep, rig at 127.0.0.1:47100, --compose none"), ran
