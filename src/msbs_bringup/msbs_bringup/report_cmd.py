"""Metrics table, each bag's verdict (the same as `msbs run`'s: msbs_report.verdict, on
what the bag holds), what produced each bag, and plots: one figure per bag (<name>.png:
deviation, disturbance and estimate, coil voltage) and, for several bags, compare.png
with all of them (a zoomed panel where the swings differ by more than 5x). The exit code
says whether the bags could be reported, not whether their runs passed: each verdict is
printed and in metrics.json."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import cast

import msbs_bag as bag
from msbs_bringup import bag_dof6_cmd
from msbs_report.report import (
    IncompleteBagError,
    Run,
    bag_verdict,
    format_meta,
    format_table,
    load_run,
    run_names,
    write_metrics,
)
from msbs_report.verdict import VERDICT_PARAMS

HELP = "metrics table (JSON) and PNG plots from bags"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs report`."""
    p.add_argument("bags", nargs="+", help="bag directories (bags/NAME)")
    p.add_argument("--out", default="reports", help="output directory (default: reports)")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="the runs' simulated duration: a bag holding fewer steps is incomplete too",
    )
    limit = VERDICT_PARAMS["late_commands_limit"]
    p.add_argument(
        "--late-limit",
        type=float,
        default=limit.default,
        metavar="PCT",
        help="a real-time run fails its verdict when more than PCT %% of its commands "
        f"missed their period, as in msbs run (default: {limit.default:g})",
    )
    p.add_argument(
        "--allow-incomplete",
        action="store_true",
        help="report a bag whose loop topics miss steps (refused by default), "
        "flagged in the table and metrics.json",
    )


def run(args: argparse.Namespace) -> int:
    """Run `msbs report`: the comparison table, metrics.json and figures of the given bags;
    the exit code (1 for an incomplete bag, 2 for a bad option or a bag that cannot be
    read)."""
    out = Path(args.out)
    refused = _refused_option(args, out)
    if refused:
        print(f"msbs report: {refused}", file=sys.stderr)
        return 2
    dof6 = bag_dof6_cmd.holds_dof6(args.bags)
    if dof6 is None:
        print("msbs report: one-axis and 6-DOF bags cannot share a report", file=sys.stderr)
        return 2
    if dof6:
        return bag_dof6_cmd.report(args)
    try:
        runs = [
            load_run(b, name, allow_incomplete=args.allow_incomplete, duration_s=args.duration)
            for b, name in zip(args.bags, run_names(args.bags), strict=True)
        ]
    except IncompleteBagError as exc:
        print(
            f"msbs report: {exc}\n(--allow-incomplete reports it anyway, flagged)", file=sys.stderr
        )
        return 1
    except (bag.BagError, OSError) as exc:
        print(f"msbs report: {exc}", file=sys.stderr)
        return 2
    for r in runs:
        for line in r.notes:
            print(f"note: {r.name}: {line}")
        if r.gaps:
            print(
                f"msbs report: WARNING: {r.name} is incomplete (--allow-incomplete); its "
                "metrics cover part of the run only:\n  " + "\n  ".join(r.gaps),
                file=sys.stderr,
            )
    from msbs_report import plots  # matplotlib is slow to import: only when plotting

    out.mkdir(parents=True, exist_ok=True)
    verdicts = {r.name: bag_verdict(r, args.late_limit) for r in runs}
    table = write_metrics(runs, out, verdicts)
    print(format_table(table))
    _print_verdicts(verdicts)
    for r in runs:
        print(format_meta(r))
    pngs = [
        plots.case([r], out / (r.name.replace("/", "_") + ".png"), f"{r.name} ({_what(r)})")
        for r in runs
    ]
    if len(runs) > 1:
        pngs.append(plots.case(runs, out / "compare.png", ", ".join(r.name for r in runs)))
    for png in pngs:
        print(f"wrote {png}")
    print(f"wrote {out / 'metrics.json'}")
    return 0


def _refused_option(args: argparse.Namespace, out: Path) -> str:
    """Why an option is refused (--out, --duration, --late-limit), or ""."""
    if out.exists() and not out.is_dir():
        return f"--out {out} exists and is not a directory"
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        return f"--duration {args.duration:g}: must be a positive number of seconds"
    if not 0.0 <= args.late_limit <= 100.0:
        return f"--late-limit {args.late_limit:g}: must be a share of the commands, 0-100 %"
    return ""


def _print_verdicts(verdicts: Mapping[str, Mapping[str, object]]) -> None:
    """Each bag's verdict, its failures (kind: text) and notes, a line each."""
    for name, v in verdicts.items():
        # bag_verdict(): failures a list of {kind, text}, notes a list of text.
        failures = cast("list[Mapping[str, str]]", v["failures"])
        status = "ok" if v["status"] == "ok" else "FAILED"
        print(f"verdict: {name}: {status} (from {v['from']})")
        for f in failures:
            print(f"  {f['kind']}: {f['text']}")
        for note in cast("list[str]", v["notes"]):
            print(f"  note: {note}")


def _what(r: Run) -> str:
    """The run's preset, scenario and controller as the bag stores them."""
    from msbs_bag.meta import value

    meta = r.meta
    if not meta:
        return "no stored parameters"

    def said(name: str) -> str:  # a parameter no node of the bag declares: never "None"
        v = value(meta, name)
        return "not stored" if v is None else str(v)

    # A rig's bag has no plant model, so no load setting: the load was the rig's own.
    load = "the rig's own" if value(meta, "rig_address") is not None else said("disturbance")
    return (
        f"{said('preset')}, {load} load, {said('estimator')} estimator, compensation "
        f"{said('compensation')}"
    )
