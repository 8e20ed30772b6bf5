"""The options that name one case (preset, scenario, controller, duration, seed, --set),
shared by `msbs run` and `msbs sim`; what each scenario and controller name means is
msbs_report.choices."""

from __future__ import annotations

import argparse
from collections.abc import Collection

from msbs.params import PRESETS
from msbs.plant.disturbance import SCENARIOS

__all__ = ["add_case_arguments"]


def add_case_arguments(
    p: argparse.ArgumentParser,
    controllers: Collection[str],
    *,
    controller_help: str,
    duration: float,
    set_help: str,
) -> None:
    """The options naming one case, in this order: --preset, --scenario, --controller
    (one of `controllers`), --duration (default `duration` s), --seed and --set."""
    p.add_argument(
        "--preset",
        default="paper-sim",
        choices=PRESETS,
        help="parameter set: paper-sim (the paper's simulation) or rig",
    )
    p.add_argument(
        "--scenario", default="square", choices=tuple(SCENARIOS), help="disturbance load (below)"
    )
    p.add_argument("--controller", default="dfcf", choices=tuple(controllers), help=controller_help)
    p.add_argument(
        "--duration",
        type=float,
        default=duration,
        help="simulated seconds, at most 600 (every sample is kept)",
    )
    p.add_argument("--seed", type=int, help="seed of the sensor noise and random profiles")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help=set_help)
