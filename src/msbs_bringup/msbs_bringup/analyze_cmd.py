"""Disturbance rejection across frequency: |x/f_d| by sine sweeps of the offline loop,
next to the prediction of the linearised loop that the stability check builds
(msbs/analysis/frequency.py), for each controller; writes a PNG (log axes, the oracle
dashed) and a JSON of every point, and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from msbs.analysis.frequency import Point, log_frequencies, measure
from msbs.control.oracle import ORACLE
from msbs.loop.simulator import SIM_CONTROLLERS
from msbs.params import PRESETS, ParamError, parse_assignment

HELP = "disturbance-to-position gain by sine sweeps, against the linearised loop"
DEFAULT_CONTROLLERS = ("pid", "dfcf", "leso", ORACLE)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs analyze`."""
    p.add_argument("--preset", default="paper-sim", choices=PRESETS)
    p.add_argument(
        "--controllers",
        nargs="+",
        default=list(DEFAULT_CONTROLLERS),
        choices=tuple(SIM_CONTROLLERS),
        metavar="NAME",
        help=f"controllers to sweep (default: {' '.join(DEFAULT_CONTROLLERS)}; "
        f"any of {', '.join(SIM_CONTROLLERS)})",
    )
    p.add_argument("--from", dest="lo", type=float, default=0.1, help="lowest frequency [Hz]")
    p.add_argument("--to", dest="hi", type=float, default=200.0, help="highest frequency [Hz]")
    p.add_argument("--per-decade", type=int, default=6, help="frequencies per decade")
    p.add_argument(
        "--freqs",
        type=float,
        nargs="+",
        metavar="HZ",
        help="these frequencies instead of --from/--to/--per-decade",
    )
    p.add_argument(
        "--amplitude",
        type=float,
        default=1e-3,
        help="sine load amplitude [N] (default 1 mN: small enough to stay linear)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override any parameter (repeatable)",
    )
    p.add_argument(
        "--out",
        default="reports/analyze",
        help="directory for frequency_response.png/.json (default reports/analyze)",
    )
    p.add_argument("--no-plot", action="store_true", help="JSON and table only")
    p.add_argument("--json", action="store_true", help="print the JSON instead of the table")


def plot(results: dict[str, list[Point]], path: Path, title: str) -> Path:
    """|x/f_d| in mm/N against frequency, log-log: predicted lines, measured markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    for name, pts in results.items():
        f = [p.freq_hz for p in pts]
        style = "--" if name == ORACLE else "-"
        (line,) = ax.loglog(
            f, [p.predicted * 1e3 for p in pts], style, lw=1.4, label=f"{name} (linearised loop)"
        )
        ax.loglog(
            f,
            [p.measured * 1e3 for p in pts],
            "o",
            ms=4,
            mfc="none",
            color=line.get_color(),
            label=f"{name} (simulator sweep)",
        )
    ax.set_xlabel("disturbance frequency [Hz]")
    ax.set_ylabel("|x / f_d| [mm/N]")
    ax.set_title(title)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    """Run `msbs analyze`: sweep the frequencies for each controller, write the table, the
    JSON and the figure; the exit code."""
    over: dict[str, object] = dict(parse_assignment(s) for s in args.set)
    if not (args.amplitude > 0.0):
        raise ParamError(f"--amplitude {args.amplitude!r} must be a positive force in N")
    try:
        freqs = args.freqs or log_frequencies(args.lo, args.hi, args.per_decade)
        t0 = time.monotonic()
        results = {
            c: measure(args.preset, c, freqs, args.amplitude, over)
            for c in dict.fromkeys(args.controllers)
        }
    except ValueError as exc:
        if isinstance(exc, ParamError):
            raise
        print(f"msbs analyze: {exc}", file=sys.stderr)
        return 2
    wall = time.monotonic() - t0
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"msbs analyze: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    worst = max(abs(p.diff_db) for pts in results.values() for p in pts)
    doc = {
        "preset": args.preset,
        "amplitude_N": args.amplitude,
        "overrides": over,
        "wall_s": wall,
        "worst_diff_db": worst,
        "controllers": {c: [p.as_dict() for p in pts] for c, pts in results.items()},
    }
    (out / "frequency_response.json").write_text(json.dumps(doc, indent=2) + "\n")
    made = [out / "frequency_response.json"]
    if not args.no_plot:
        made.append(
            plot(
                results,
                out / "frequency_response.png",
                f"Disturbance to position, {args.preset}, sine {args.amplitude:g} N",
            )
        )
    if args.json:
        print(json.dumps(doc))
        return 0
    _print_table(results, freqs, worst, wall)
    for m in made:
        print(f"wrote {m}")
    return 0


def _print_table(
    results: Mapping[str, list[Point]], freqs: Sequence[float], worst_db: float, wall: float
) -> None:
    """Measured against predicted response per frequency and controller [mm/N] (and
    their difference [dB]), a * where the voltage saturated."""
    names = list(results)
    print(f"{'f [Hz]':>8}  " + "  ".join(f"{n + ' meas/pred [mm/N] (dB)':>36}" for n in names))
    for k, f in enumerate(freqs):
        cells = []
        for n in names:
            p = results[n][k]
            flag = "*" if p.saturated_fraction > 0.0 else " "
            cells.append(
                f"{p.measured * 1e3:11.5g} / {p.predicted * 1e3:11.5g} ({p.diff_db:+.3f}){flag}"
            )
        print(f"{f:8.3g}  " + "  ".join(f"{c:>36}" for c in cells))
    print("* the coil voltage reached the chopper limit u_max in the measured window")
    print(f"worst |measured - predicted|: {worst_db:.3f} dB; {wall:.1f} s")
