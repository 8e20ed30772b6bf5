"""`msbs balance-accuracy`: the balance's stated accuracy, measured in the offline loop.

Runs each estimator's loop (TD: the paper's DFCF; LESO: the `leso` loop) under the step,
square, random and aero loads with sensor noise on, puts the estimator's stream through
the balance core, and prints rms, peak and static error (% of full scale) against the
true f_d and the -3 dB bandwidth from a stepped-sine load (msbs.analysis.balance_accuracy).
"""

from __future__ import annotations

import argparse
import json

from msbs.analysis.balance_accuracy import LOADS, LOOPS, format_rows, table
from msbs.params import PRESETS, parse_assignment

HELP = "the balance's accuracy against the true load, per estimator and load (offline)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs balance`."""
    p.add_argument("--preset", default="paper-sim", choices=PRESETS)
    p.add_argument(
        "--estimator",
        action="append",
        choices=tuple(LOOPS),
        help="estimator (repeatable; default both)",
    )
    p.add_argument("--load", action="append", choices=LOADS, help="load (repeatable; default all)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a balance parameter (output_rate, bandwidth, method, ...) or a "
        "model/sensor parameter of the loop (repeatable)",
    )
    p.add_argument("--json", action="store_true", help="print the rows as JSON")


def run(args: argparse.Namespace) -> int:
    """Run `msbs balance`: the balance's stated accuracy per estimator and load, as a table
    or JSON; the exit code."""
    from msbs.balance.params import BALANCE_PARAMS
    from msbs.loop.simulator import ALL_PARAMS

    bal: dict[str, object] = {}
    model: dict[str, object] = {}
    for text in args.set:
        name, value = parse_assignment(text)
        if name in ALL_PARAMS:
            model[name] = value
        else:
            BALANCE_PARAMS[name]  # raises ParamError naming the known ones
            bal[name] = value
    rows = table(
        args.preset, args.estimator or tuple(LOOPS), args.load or LOADS, args.duration, bal, model
    )
    if args.json:
        print(json.dumps(rows))
    else:
        first = rows[0]
        print(
            f"balance: method {first['method']}, output {first['output_rate_hz']:g} Hz, "
            f"filter delay {first['delay_ms']:.1f} ms (stamped out); % of full scale"
        )
        print(format_rows(rows))
    return 0
