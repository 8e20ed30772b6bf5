"""Run plant, sensors, estimator and controller in one loop at T_s, without ROS.

Prints what it ran, the swing and effort metrics (msbs.analysis.metrics) and the two
verdicts: small_signal_stable (the linearised loop's spectral radius < 1) and
held_in_gap (the rod stayed in the gap, the voltage not pinned at its limit).
--sweep NAME=V1,V2,... runs once per value (one --sweep per command); --csv writes the
time series, --plot a figure (for a sweep: every run and swing against voltage rms,
e.g. the paper's Fig. 8 with --sweep k_m=0,90,100,105).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from msbs.analysis import metrics
from msbs.analysis.metrics import oracle_ratios
from msbs.control.oracle import ORACLE
from msbs.loop.simulator import SIM_CONTROLLERS, SimResult, settings, simulate
from msbs.params import ParamError, number, parse_assignment
from msbs.plant.disturbance import SCENARIOS
from msbs_bringup import case_options, params_file, sim_dof6
from msbs_report import choices
from msbs_report.verdict import EXIT_FAILED, EXIT_OK

HELP = "offline closed-loop simulation (no ROS)"
EPILOG = choices.epilog(SCENARIOS, SIM_CONTROLLERS)
METRICS = (
    *metrics.KEYS,
    "small_signal_stable",
    "held_in_gap",
    "spectral_radius",
    "swing_vs_oracle",
    "max_dev_vs_oracle",
    "voltage_rms_vs_oracle",
    "sim_s",
    "wall_s",
)
SWEEP_COLUMNS = (
    "swing_mm",
    "max_dev_mm",
    "estimate_error_rms_N",
    "voltage_rms_V",
    "voltage_rms_above_50Hz_V",
    "saturated_fraction",
    "small_signal_stable",
    "held_in_gap",
    "swing_vs_oracle",
    "voltage_rms_vs_oracle",
)
SERIES = ("t", "x", "y", "current", "voltage", "f_d", "f_hat")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs sim`."""
    case_options.add_case_arguments(
        p,
        SIM_CONTROLLERS,
        controller_help=f"estimator and compensation (below); {ORACLE}: the bound, given the "
        "true disturbance one sample late (msbs/control/oracle.py); every "
        "run also reports its swing and voltage rms as multiples of the "
        "oracle's for the same settings",
        duration=10.0,
        set_help="override any parameter (repeatable)",
    )
    params_file.unset_defaults(p)  # a --params-file may set what was not given
    p.add_argument(
        "--params-file",
        metavar="YAML",
        help="the model's parameters from a ROS 2 parameter file, as msbs run reads it "
        "(docs/params-file.md); --set and the options given win over it",
    )
    p.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="NAME=V1,V2,...",
        help="one run per value, one row each (one --sweep per command)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument(
        "--csv",
        metavar="FILE",
        help="write the time series (t, x, y, current, voltage, f_d, f_hat; SI "
        "units; a sweep adds a column for the swept value)",
    )
    p.add_argument("--plot", metavar="PNG", help="write a figure of the run(s)")
    sim_dof6.add_dof_argument(p)  # --dof {1,6}; the 6-DOF run is sim_dof6's


def overrides(args: argparse.Namespace, controller: str | None = None) -> dict[str, object]:
    """The `--set NAME=VALUE` parameters, over `--seed` as the sensor and disturbance seeds,
    over the --params-file's values (those an explicit --scenario, or `controller`, or an
    explicit --controller, sets left out: msbs_bringup.params_file)."""
    out: dict[str, object] = dict(getattr(args, "file_values", {}))
    if out:
        mode = controller or (args.controller if params_file.explicit(args, "controller") else None)
        out = {k: v for k, v in out.items() if k not in SIM_CONTROLLERS.get(mode or "", {})}
        if params_file.explicit(args, "scenario"):
            out = {k: v for k, v in out.items() if k not in SCENARIOS[args.scenario]}
    if args.seed is not None:
        out.update(sensor_seed=args.seed, disturbance_seed=args.seed)
    out.update(parse_assignment(s) for s in args.set)
    return out


def run_one(
    args: argparse.Namespace, extra: dict[str, object], controller: str | None = None
) -> SimResult:
    """Simulate one run of the command's preset and scenario with `controller` (default: the
    command's) and the `extra` parameters."""
    values = settings(
        args.preset,
        args.scenario,
        controller or args.controller,
        {**overrides(args, controller), **extra},
    )
    return simulate(values, args.duration)


def with_oracle(
    args: argparse.Namespace, res: SimResult, extra: dict[str, object]
) -> dict[str, object]:
    """The run's metrics, and its swing and effort against the oracle's with the same
    settings."""
    m = res.metrics()
    oracle = m if args.controller == ORACLE else run_one(args, extra, ORACLE).metrics()
    m.update(oracle_ratios(m, oracle))
    return m


def _fmt(v: object) -> str:
    """A figure as printed: 6 significant digits, a figure without a value "n/a" (never
    Python's None; its reason is metrics.not_known)."""
    if v is None:
        return "n/a"
    return f"{v:.6g}" if isinstance(v, float) else str(v)  # 0.99985 must not print as 1.000


def _check_outputs(args: argparse.Namespace) -> None:
    for opt, path in (("--csv", args.csv), ("--plot", args.plot)):
        if path and not Path(path).parent.is_dir():
            raise ParamError(f"{opt} {path}: its directory {Path(path).parent} does not exist")


def run(args: argparse.Namespace) -> int:
    """Run `msbs sim`: one run, or a --sweep of one parameter, printed (or as JSON) with the
    oracle's ratios, optionally saved as CSV and plotted; the exit code."""
    if getattr(args, "dof", 1) == 6:
        return sim_dof6.run(args)
    if len(args.sweep) > 1:
        raise ParamError(
            f"one --sweep per command, got {len(args.sweep)}: "
            f"{' and '.join(args.sweep)}; run them one after the other"
        )
    _check_outputs(args)
    params_file.settle(args)
    if args.params_file:
        args.file_values = params_file.apply_to_sim(args)
        params_file.name_case(
            args, settings(args.preset, args.scenario, args.controller, overrides(args))
        )
    what = choices.header(args.preset, args.scenario, args.controller, args.duration)
    if args.sweep:
        name, results = _sweep(args, what)
    else:
        name, results = None, [(args.controller, _single(args, what))]
    if args.csv:
        _write_csv(Path(args.csv), results, name)
        print(f"wrote {args.csv}", file=sys.stderr)
    if args.plot:
        _plot(args, results)
        print(f"wrote {args.plot}", file=sys.stderr)
    return _verdict(results, swept=name is not None)


def _verdict(results: list[tuple[str, SimResult]], swept: bool) -> int:
    """The exit code: a single run that lost the rod or ran an unstable loop failed (exit
    3, named on stderr), as a failed `msbs run` does. A sweep explores: its rows say
    `held_in_gap` and `small_signal_stable` each, and the lost ones are named here."""
    failed = []
    for label, res in results:
        why = []
        if not res.held_in_gap:
            why.append("the rod left the coil gap")
        if not res.spectral_radius < 1.0:
            why.append(
                f"the loop is unstable at the target (spectral radius {res.spectral_radius:.6g})"
            )
        if why:
            failed.append(f"{label}: {'; '.join(why)}")
    if not failed:
        return EXIT_OK
    if swept:
        print(
            f"msbs sim: {len(failed)} of {len(results)} runs failed: " + ", ".join(failed),
            file=sys.stderr,
        )
        return EXIT_OK
    print(f"msbs sim: FAILED: {failed[0].split(': ', 1)[1]}", file=sys.stderr)
    return EXIT_FAILED


def _sweep(args: argparse.Namespace, what: str) -> tuple[str, list[tuple[str, SimResult]]]:
    """--sweep NAME=V1,V2,...: a run per value, printed as a table (or JSON rows); the
    swept name and the runs by label."""
    name, text = parse_assignment(args.sweep[0])
    values = [v for v in text.split(",") if v]
    if not values:
        raise ParamError(f"--sweep {name}= needs at least one value")
    results = [(f"{name}={v}", run_one(args, {name: v})) for v in values]
    rows = [
        {name: v, **with_oracle(args, res, {name: v})}
        for v, (_n, res) in zip(values, results, strict=True)
    ]
    if args.json:
        print(json.dumps({"ran": what, "sweep": name, "rows": rows}))
        return name, results
    print(f"msbs sim: {what}, sweeping {name}")
    cols = (name, *SWEEP_COLUMNS)
    w = max(len(c) for c in cols)
    print("  ".join(f"{c:>{w}}" for c in cols))
    for row in rows:
        print("  ".join(f"{_fmt(row[c]):>{w}}" for c in cols))
    for c in cols:  # what each n/a column means, once
        missing = [r for r in rows if r[c] is None]
        if missing:
            print(f"{c}: {metrics.not_known(c, missing[0])}")
    return name, results


def _single(args: argparse.Namespace, what: str) -> SimResult:
    """One run, its metrics printed (or as JSON) with the oracle's ratios."""
    res = run_one(args, {})
    m = with_oracle(args, res, {})
    if args.json:
        print(
            json.dumps(
                {
                    "preset": args.preset,
                    "scenario": args.scenario,
                    "controller": args.controller,
                    "duration_s": args.duration,
                    "ran": what,
                    **m,
                }
            )
        )
        return res
    print(f"msbs sim: {what}")
    for k in METRICS:
        print(f"{k:>26}: {_fmt(m[k]) if m[k] is not None else metrics.not_known(k, m)}")
    return res


def _write_csv(path: Path, results: list[tuple[str, SimResult]], swept: str | None) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(([swept] if swept else []) + list(SERIES))
        for label, res in results:
            cols = [getattr(res, c) for c in SERIES]
            lead = [label.split("=", 1)[1]] if swept else []
            for row in zip(*cols, strict=True):
                w.writerow(lead + [repr(float(v)) for v in row])


def _plot(args: argparse.Namespace, results: list[tuple[str, SimResult]]) -> None:
    from msbs_report import plots
    from msbs_report.report import from_sim

    runs = [from_sim(res, label) for label, res in results]
    trade: list[tuple[str, float, float]] = []
    if args.sweep:
        # The effort floor (the PID) and the bound (the oracle) on the same load.
        for ref in ("pid", ORACLE):
            m = run_one(args, {}, controller=ref).metrics()
            trade.append((ref, number(m["voltage_rms_V"]), number(m["swing_mm"])))
        for label, res in results:
            m = res.metrics()
            if m["swing_mm"] is not None:
                trade.append((label, number(m["voltage_rms_V"]), number(m["swing_mm"])))
    title = (
        f"msbs sim --preset {args.preset} --scenario {args.scenario} --controller "
        f"{args.controller} --duration {args.duration:g}"
        + "".join(f" --set {s}" for s in args.set)
        + (f" --sweep {args.sweep[0]}" if args.sweep else "")
    )
    plots.case(runs, Path(args.plot), title, tradeoff=trade)
