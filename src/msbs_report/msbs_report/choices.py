"""What each `--scenario` and `--controller` name means, for the commands' help and
their one-line "what ran" header (one text per name; the scenarios' values are in
msbs.plant.disturbance.SCENARIOS, the controllers' values and texts in the one list
msbs.control.params.CONTROLLERS). The options that name a case are
msbs_bringup.case_options."""

from __future__ import annotations

from collections.abc import Mapping

from msbs.control.params import CONTROLLERS

__all__ = ["CONTROLLER_TEXT", "SCENARIO_TEXT", "epilog", "header"]

SCENARIO_TEXT = {
    "none": "no load (the paper's Fig. 4 start-up)",
    "step": "0.098 N step at 1 s (the rig test of Section 6)",
    "square": "0.3 N on 1 s, off 1 s, from 1 s (Figs. 5, 7, 8)",
    "random": "uniform random load in +-0.4 N held 5 ms, from 1 s (Fig. 9)",
    "aero": "wind-on ramp to 0.3 N drag in 0.5 s plus 0.05 N rms buffeting (beyond the paper)",
    # msbs run --rig (msbs_report.run_summary.RIG_SCENARIO): not a --scenario choice.
    "rig": "the rig's own load, set at the rig: the host's --scenario does not reach it",
}
# Each controller's text is its entry's in the one list (msbs.control.params.CONTROLLERS).
CONTROLLER_TEXT = {m.name: m.text for m in CONTROLLERS}


def epilog(scenarios: Mapping[str, object], controllers: Mapping[str, object]) -> str:
    """The help's closing text: every scenario and controller name with its meaning."""
    lines = ["scenarios:"]
    lines += [f"  {n:<13} {SCENARIO_TEXT.get(n, '')}" for n in scenarios]
    lines += ["controllers:"]
    lines += [f"  {n:<13} {CONTROLLER_TEXT.get(n, '')}" for n in controllers]
    return "\n".join(lines)


def header(preset: str, scenario: str, controller: str, duration: float) -> str:
    """One line saying what a run is: preset, scenario and controller with their
    meanings, and its length."""
    return (
        f"preset {preset}, scenario {scenario} ({SCENARIO_TEXT.get(scenario, '?')}), "
        f"controller {controller} ({CONTROLLER_TEXT.get(controller, '?')}), "
        f"{duration:g} s"
    )
