"""Metrics and plots from recorded bags (several bags overlay, as in the paper)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from msbs_bringup import bag
from msbs_bringup.report import (IncompleteBagError, format_table, load_run, run_names,
                                 write_metrics)

HELP = "metrics table (JSON) and PNG plots from bags"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="+", help="bag directories (bags/NAME)")
    p.add_argument("--out", default="reports", help="output directory (default: reports)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="the runs' simulated duration: a bag holding fewer steps is "
                        "incomplete too")
    p.add_argument("--allow-incomplete", action="store_true",
                   help="report a bag whose loop topics miss steps (refused by default), "
                        "flagged in the table and metrics.json")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"msbs report: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        print(f"msbs report: --duration {args.duration:g}: must be a positive number of "
              "seconds", file=sys.stderr)
        return 2
    try:
        runs = [load_run(b, name, allow_incomplete=args.allow_incomplete,
                         duration_s=args.duration)
                for b, name in zip(args.bags, run_names(args.bags), strict=True)]
    except IncompleteBagError as exc:
        print(f"msbs report: {exc}\n(--allow-incomplete reports it anyway, flagged)",
              file=sys.stderr)
        return 1
    except (bag.BagError, OSError) as exc:
        print(f"msbs report: {exc}", file=sys.stderr)
        return 2
    for r in runs:
        for line in r.notes:
            print(f"note: {r.name}: {line}")
        if r.gaps:
            print(f"msbs report: WARNING: {r.name} is incomplete (--allow-incomplete); its "
                  "metrics cover part of the run only:\n  " + "\n  ".join(r.gaps),
                  file=sys.stderr)
    from msbs_bringup import plots  # matplotlib is slow to import: only when plotting

    out.mkdir(parents=True, exist_ok=True)
    table = write_metrics(runs, out)
    print(format_table(table))
    for png in (plots.position(runs, out / "position.png"),
                plots.disturbance(runs, out / "disturbance.png"),
                plots.coil(runs, out / "coil.png")):
        print(f"wrote {png}")
    print(f"wrote {out / 'metrics.json'}")
    return 0
