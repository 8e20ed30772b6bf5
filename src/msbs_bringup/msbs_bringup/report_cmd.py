"""Metrics table, what produced each bag, and plots: one figure per bag (<name>.png:
deviation, disturbance and estimate, coil voltage) and, for several bags, compare.png
with all of them (a zoomed panel where the swings differ by more than 5x)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from msbs_bringup import bag
from msbs_bringup.report import format_meta, format_table, load_run, write_metrics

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
    for r in runs:
        print(format_meta(r))
    pngs = [plots.case([r], out / f"{r.name}.png", f"{r.name} ({_what(r)})") for r in runs]
    if len(runs) > 1:
        pngs.append(plots.case(runs, out / "compare.png", ", ".join(r.name for r in runs)))
    for png in pngs:
        print(f"wrote {png}")
    print(f"wrote {out / 'metrics.json'}")
    return 0


def _what(r: object) -> str:
    """The run's preset, scenario and controller as the bag stores them."""
    from msbs_bringup.bag_meta import value

    meta = r.meta  # type: ignore[attr-defined]
    if not meta:
        return "no stored parameters"
    return (f"{value(meta, 'preset')}, {value(meta, 'disturbance')} load, "
            f"{value(meta, 'estimator')} estimator, compensation "
            f"{value(meta, 'compensation')}")
