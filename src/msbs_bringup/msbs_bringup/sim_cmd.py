"""Run plant, sensors, estimator and controller in one loop at T_s, without ROS."""

from __future__ import annotations

import argparse
import json

from msbs_controller.oracle import ORACLE
from msbs_plant.disturbance import SCENARIOS
from msbs_plant.params import PRESETS, ParamError, parse_assignment

from msbs_bringup.metrics import oracle_ratios
from msbs_bringup.simulator import SIM_CONTROLLERS, settings, simulate

HELP = "offline closed-loop simulation (no ROS)"
METRICS = ("swing_mm", "max_dev_mm", "rms_dev_mm", "disturbance_est_rms_N", "stable",
           "spectral_radius", "swing_vs_oracle", "max_dev_vs_oracle", "sim_s", "wall_s")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper-sim", choices=PRESETS)
    p.add_argument("--scenario", default="square", choices=tuple(SCENARIOS))
    p.add_argument("--controller", default="dfcf", choices=tuple(SIM_CONTROLLERS),
                   help=f"{ORACLE}: the bound, given the true disturbance one sample late "
                        "(msbs_controller/oracle.py); every run also reports its swing as "
                        "a multiple of the oracle's for the same settings")
    p.add_argument("--duration", type=float, default=10.0,
                   help="simulated seconds, at most 600 (every sample is kept)")
    p.add_argument("--seed", type=int, help="seed of the sensor noise and random profiles")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override any parameter (repeatable)")
    p.add_argument("--sweep", metavar="NAME=V1,V2,...", help="one run per value, one row each")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def overrides(args: argparse.Namespace) -> dict[str, object]:
    out: dict[str, object] = dict(parse_assignment(s) for s in args.set)
    if args.seed is not None:
        out.setdefault("sensor_seed", args.seed)
        out.setdefault("disturbance_seed", args.seed)
    return out


def run_one(args: argparse.Namespace, extra: dict[str, object]) -> dict[str, object]:
    """The run's metrics, and its swing against the oracle's with the same settings."""
    over = {**overrides(args), **extra}
    m = simulate(settings(args.preset, args.scenario, args.controller, over),
                 args.duration).metrics()
    oracle = m if args.controller == ORACLE else simulate(
        settings(args.preset, args.scenario, ORACLE, over), args.duration).metrics()
    m.update(oracle_ratios(m, oracle))
    return m


def _fmt(v: object) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)  # 0.99985 must not print as 1.000


def run(args: argparse.Namespace) -> int:
    if args.sweep:
        name, text = parse_assignment(args.sweep)
        values = [v for v in text.split(",") if v]
        if not values:
            raise ParamError(f"--sweep {name}= needs at least one value")
        rows = [{name: v, **run_one(args, {name: v})} for v in values]
        if args.json:
            print(json.dumps(rows))
        else:
            cols = (name, *METRICS)
            print("  ".join(f"{c:>12}" for c in cols))
            for row in rows:
                print("  ".join(f"{_fmt(row[c]):>12}" for c in cols))
        return 0
    m = run_one(args, {})
    if args.json:
        print(json.dumps(m))
    else:
        for k in METRICS:
            print(f"{k:>22}: {_fmt(m[k])}")
    return 0
