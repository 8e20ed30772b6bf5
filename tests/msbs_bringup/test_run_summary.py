"""What the summaries say (issue 25, "Rough edges"): a `--rig` run names the rig's load,
never the host's --scenario (msbs_report.run_summary; the whole path, a run on the
emulator, is tests/graph/test_run_rig.py); `msbs sim`, `msbs run` and `msbs report`
print a figure without a value as "n/a" and why, never Python's None (JSON: null)."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from typing import Any

import pytest

from msbs.loop.simulator import settings, simulate
from msbs_bringup.cli import main
from msbs_bringup.report_cmd import _what
from msbs_report import report, run_summary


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


def test_sim_prints_n_a_with_its_reason_never_none(capsys: pytest.CaptureFixture[str]) -> None:
    """A run shorter than the metrics' 1 s settling window, with the PID (no estimate):
    every metric is None; the text said "None" for each (before), JSON says null."""
    assert main(["sim", "--controller", "pid", "--duration", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "None" not in out, out
    assert "swing_mm: n/a (the metrics start at 1 s; the run is 0.5 s)" in out
    assert "estimate_error_rms_N: n/a (this controller uses no estimate)" in out
    assert "swing_vs_oracle: n/a (the metrics start at 1 s" in out
    assert main(["sim", "--controller", "pid", "--duration", "0.5", "--sweep", "k_p=400"]) == 0
    out = capsys.readouterr().out
    assert "None" not in out and out.splitlines()[2].split()[1] == "n/a", out
    assert "\nswing_mm: n/a (the metrics start at 1 s; the run is 0.5 s)\n" in out
    assert main(["sim", "--controller", "pid", "--duration", "0.5", "--json"]) == 0
    raw = capsys.readouterr().out
    assert '"swing_mm": null' in raw and json.loads(raw)["estimate_error_rms_N"] is None


def test_run_summary_says_n_a_and_none_with_their_meaning(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A rig run: no true load, so no estimate error; a lockstep node with no latency
    samples ("nan") and an empty refusal or reason ("")."""
    s = summary(
        scenario="rig",
        rig="127.0.0.1:47100",
        swing_mm=1.5,
        estimate_error_rms_N=None,
        estimate_samples=0,
        sim_s=1.5,
        nodes={"plant": {"loop_p50_us": "nan", "estop_reason": "", "bound_writer": "None"}},
    )
    run_summary.print_summary(s)
    out = capsys.readouterr().out
    assert "None" not in out and "=nan" not in out, out
    assert "estimate_error_rms_N: n/a (no valid estimate against a known load" in out
    assert "plant: loop_p50_us=n/a estop_reason=none bound_writer=n/a" in out


def test_report_names_what_a_bag_does_not_store_never_none() -> None:
    """A rig's bag: no plant model, so no load setting; no version or command stored."""
    res = simulate(settings("paper-sim", "square", "dfcf"), 0.05)
    params = {
        "plant": {"preset": "paper-sim", "rig_address": "10.0.0.2"},
        "controller": {"compensation": "voltage"},
    }
    run = replace(report.from_sim(res, "rig"), meta={"parameters": params})
    what, meta = _what(run), report.format_meta(run)
    assert "None" not in what + meta, (what, meta)
    assert what == ("paper-sim, the rig's own load, not stored estimator, compensation voltage"), (
        what
    )
    assert meta.startswith("produced by: rig: msbs (version not stored); (command not stored)")
