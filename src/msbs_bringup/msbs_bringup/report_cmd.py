"""Metrics and plots from recorded bags (several bags overlay, as in the paper)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from msbs_bringup import bag
from msbs_bringup.report import format_table, load_run, write_metrics

HELP = "metrics table (JSON) and PNG plots from bags"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="+", help="bag directories (bags/NAME)")
    p.add_argument("--out", default="reports", help="output directory (default: reports)")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"msbs report: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    try:
        runs = [load_run(b) for b in args.bags]
    except (bag.BagError, OSError) as exc:
        print(f"msbs report: {exc}", file=sys.stderr)
        return 2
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
