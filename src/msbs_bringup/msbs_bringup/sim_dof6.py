"""`msbs sim --dof 6`: the offline 6-DOF loop (msbs.sixdof.simulator, docs/model-6dof.md
Section 13), the rod held in x, y, z, pitch and yaw by the ten coils with the paper's DFCF
on x, without ROS.

The run is the library's two calls, `settings_6dof(preset, scenario, controller,
overrides)` and `simulate_6dof(values, duration)`, so its numbers are the library's. The
JSON keeps `msbs sim`'s top-level keys for x (the one-axis metrics of the x axis, coil 0's
voltage as the x pair's; the oracle's ratios are null: no oracle in 6 DOF), plus `axes`
(x, y, z, pitch, yaw: swing, maximum and rms deviation in mm or mrad, held_in_gap, and the
largest of the axis's coils' voltage rms with its saturated fraction),
`condition_number_max` of K over the run and the 6-DOF loop's own figures, and `balance`:
the 6-DOF balance's readings of the run against its true loads per axis
(msbs.analysis.sixdof_balance_accuracy; docs/balance.md).

Exit codes: 0 when the rod was held to the end, 2 for a refused option or parameter (as
`msbs sim`), 3 (msbs_report.verdict.EXIT_FAILED) when the loop lost the rod, with the way
and the time named on stderr (the JSON or the table is printed either way).

Lift-off from the support (`--scenario liftoff`, the seed's Figure 10; docs/model-6dof.md
Section 18): the rod rests on two edges (msbs.sixdof.support), is lifted to hover along a
1 s minimum-jerk ramp, then takes the 0.098 N x step; the JSON adds `liftoff` (lift-off
time, rise time, overshoot, each axis's largest deviation during the lift and after the
step, the coil voltages' peaks against u_max) and the table prints it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping

from msbs.analysis import metrics, sixdof_balance_accuracy
from msbs.analysis.metrics import oracle_ratios
from msbs.params import ParamError, parse_assignment
from msbs.sixdof.controller import AXES
from msbs.sixdof.simulator import (
    SIXDOF_CONTROLLERS,
    SIXDOF_OFFLINE_SCENARIOS,
    SIXDOF_SCENARIOS,
    SixDofResult,
    settings_6dof,
    simulate_6dof,
)
from msbs_bringup import params_file
from msbs_report.choices import CONTROLLER_TEXT
from msbs_report.verdict import EXIT_FAILED, EXIT_OK

__all__ = ["LIFTOFF", "SCENARIO_TEXT", "add_dof_argument", "result_json", "run"]

# The lift-off from the support (module docstring).
LIFTOFF = "liftoff"
# What each 6-DOF `--scenario` means (msbs.sixdof.simulator.SIXDOF_SCENARIOS).
SCENARIO_TEXT = {
    "hover": "from 5 mm (x), 1 mm (y, z) and 10 mrad (pitch, yaw) off, at rest, no current",
    "square": "the one-axis square x-load: 0.3 N on 1 s, off 1 s, from 1 s",
    "y-step": "0.05 N side force along +y from 1 s",
    "pitch-step": "1 mN m pitching moment from 1 s",
    LIFTOFF: "rest on the support, 1 s lift to hover from 0.5 s, 0.098 N x step at 3 s",
}
# `msbs sim` options the 6-DOF run does not take yet, and why.
_NOT_YET = {
    "sweep": "--sweep",
    "params_file": "--params-file",
    "csv": "--csv",
    "plot": "--plot",
}


def add_dof_argument(p: argparse.ArgumentParser) -> None:
    """`--dof {1,6}` on `msbs sim`, with the 6-DOF scenarios among --scenario's choices
    and in the help's closing text."""
    p.add_argument(
        "--dof",
        type=int,
        choices=(1, 6),
        default=1,
        help="1: the x axis alone (the paper's loop); 6: the rod in six degrees of freedom "
        "held by the ten coils, the DFCF on x (docs/model-6dof.md; scenarios below)",
    )
    for action in p._actions:  # argparse has no public lookup of an option's action
        if action.dest == "scenario" and action.choices is not None:
            known = tuple(action.choices)
            action.choices = known + tuple(n for n in SCENARIO_TEXT if n not in known)
    lines = [f"6-DOF scenarios (--dof 6; controllers {', '.join(SIXDOF_CONTROLLERS)}):"]
    lines += [f"  {n:<13} {text}" for n, text in SCENARIO_TEXT.items()]
    p.epilog = "\n".join([p.epilog or "", *lines]).lstrip("\n")


def _refuse_options(args: argparse.Namespace) -> None:
    """ParamError naming a `msbs sim` option the 6-DOF run does not take, or a scenario it
    does not have."""
    for dest, option in _NOT_YET.items():
        given = getattr(args, dest, None)
        if given:
            raise ParamError(f"{option} is not offered with --dof 6 yet (the one-axis loop has it)")


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    """--seed as the sensor and disturbance seeds, under the --set values."""
    out: dict[str, object] = {}
    if args.seed is not None:
        out.update(sensor_seed=args.seed, disturbance_seed=args.seed)
    out.update(parse_assignment(s) for s in args.set)
    return out


def header(args: argparse.Namespace) -> str:
    """One line saying what the 6-DOF run is."""
    return (
        f"6 DOF, preset {args.preset}, scenario {args.scenario} "
        f"({SCENARIO_TEXT.get(args.scenario, '?')}), controller {args.controller} "
        f"({CONTROLLER_TEXT.get(args.controller, '?')}), {args.duration:g} s"
    )


def result_json(args: argparse.Namespace, res: SixDofResult) -> dict[str, object]:
    """The JSON of one run: `msbs sim`'s keys (the case, then the x metrics, the oracle's
    ratios null), then the 6-DOF ones (SixDofResult.metrics), the check's verdict and why
    the rod was lost (null: held)."""
    m = res.metrics()
    return {
        "preset": args.preset,
        "scenario": args.scenario,
        "controller": args.controller,
        "duration_s": args.duration,
        "ran": header(args),
        "dof": 6,
        **m,
        **oracle_ratios(m, {}),  # no oracle in 6 DOF: the keys, with null ratios
        "stability_check": res.stability,
        "lost": res.lost(),
        # The 6-DOF balance's readings of this run against its true loads, per axis.
        "balance": sixdof_balance_accuracy.accuracy(res.settings, res),
    }


def _fmt(v: object) -> str:
    """A figure as printed (6 significant digits; a missing one "n/a")."""
    if v is None:
        return "n/a"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _print_table(out: Mapping[str, object]) -> None:
    """The run as text: the x keys of `msbs sim`, then one row per axis."""
    print(f"msbs sim: {out['ran']}")
    for k in (*metrics.KEYS, "small_signal_stable", "held_in_gap", "spectral_radius"):
        v = out.get(k)
        print(f"{k:>26}: {_fmt(v) if v is not None else metrics.not_known(k, out)}")
    for k in ("condition_number_max", "allocation_unmet_fraction", "safe_outputs"):
        print(f"{k:>26}: {_fmt(out.get(k))}")
    print(f"{'real_time_factor':>26}: {_fmt(out.get('real_time_factor'))} (the loop alone)")
    axes = out["axes"]
    assert isinstance(axes, Mapping)
    cols = ("swing", "max_dev", "rms_dev", "held_in_gap", "coil", "voltage_rms_V", "saturated")
    print("axis   unit  " + "  ".join(f"{c:>13}" for c in cols))
    for name in AXES:
        e = axes[name]
        unit = "mm" if "swing_mm" in e else "mrad"
        row = (
            e[f"swing_{unit}"],
            e[f"max_dev_{unit}"],
            e[f"rms_dev_{unit}"],
            e["held_in_gap"],
            e["coil"],
            e["voltage_rms_V"],
            e["saturated_fraction"],
        )
        print(f"{name:<6} {unit:<5} " + "  ".join(f"{_fmt(v):>13}" for v in row))
    lift = out.get("liftoff")
    if isinstance(lift, Mapping):
        _print_liftoff(lift)
    _print_balance(out["balance"])


def _print_balance(bal: object) -> None:
    """The balance's accuracy per axis (forces in mN, moments in uN m)."""
    assert isinstance(bal, Mapping)
    axes = bal["axes"]
    assert isinstance(axes, Mapping)
    print(
        f"balance ({_fmt(bal['output_rate_hz'])} Hz, -3 dB {_fmt(bal['bandwidth_3db_hz'])} Hz; "
        f"readings against the true load; roll: not measured)"
    )
    cols = ("load", "bias", "rms", "rms_band", "noise", "rms_%_load", "settling_ms")
    print("axis:  unit  " + "  ".join(f"{c:>11}" for c in cols))
    for name in AXES:
        e = axes[name]
        scale, unit = (1e6, "uNm") if name in ("pitch", "yaw") else (1e3, "mN")
        row = (
            e["load"],
            *(None if e[k] is None else e[k] * scale for k in ("bias", "rms", "rms_band", "noise")),
            e["rms_pct_amplitude"],
            e["settling_ms"],
        )
        # "x:" etc.: the motion table above has the rows named by the bare axis.
        print(f"{name + ':':<6} {unit:<5} " + "  ".join(f"{_fmt(v):>11}" for v in row))


def _print_liftoff(lift: Mapping[str, object]) -> None:
    """The lift-off figures as text (msbs.sixdof.support.liftoff_metrics)."""
    print("lift-off:")
    for k in ("liftoff_s", "contact_s", "touchdowns", "lift_height_mm", "rise_time_5pct_s"):
        print(f"{k:>26}: {_fmt(lift.get(k))}")
    for k in ("overshoot_mm", "overshoot_pct", "voltage_peak_max_V", "u_max_V"):
        print(f"{k:>26}: {_fmt(lift.get(k))}")
    for k in ("lift_max_dev", "step_max_dev"):
        devs = lift.get(k)
        if isinstance(devs, Mapping):
            print(f"{k:>26}: " + ", ".join(f"{a} {_fmt(v)}" for a, v in devs.items()))


def run(args: argparse.Namespace) -> int:
    """Run `msbs sim --dof 6`: one run of the 6-DOF loop, printed as a table or JSON; the
    exit code (module docstring)."""
    params_file.settle(args)
    _refuse_options(args)
    known = {**SIXDOF_SCENARIOS, **SIXDOF_OFFLINE_SCENARIOS}
    if args.scenario not in known:
        raise ParamError(
            f"--scenario {args.scenario} is a one-axis load: with --dof 6 allowed "
            f"{', '.join(known)}"
        )
    values = settings_6dof(args.preset, args.scenario, args.controller, _overrides(args))
    res = simulate_6dof(values, args.duration)
    out = result_json(args, res)
    if args.json:
        print(json.dumps(out))
    else:
        _print_table(out)
    reason = res.lost()
    if reason is not None:
        print(f"msbs sim: the 6-DOF loop lost the rod: {reason}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK
