"""Replay a bag's CCD positions and coil currents into a chosen estimator and controller
(lockstep: as fast as possible, deterministic; msbs_report/replay.py) and set what they
would have commanded against what was recorded: replay.json (summary and every step)
and replay.png. Without --controller/--preset both are read off the bag.

This is how a new estimator or new gains are tried on recorded (rig) data without the
rig: `msbs replay bags/NAME --controller leso --set leso_bandwidth=1500`.

--through-nodes runs the same samples through the `disturbance_estimator` and
`dfcf_controller` nodes as well (msbs_bringup/replay_nodes.py): `lockstep` (deterministic,
equal to the offline replay) or `recorded` (real time, at the pace the bag was logged).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np

import msbs_bag as bag
from msbs.control.params import CONTROLLER_MODES
from msbs.params import PRESETS, parse_assignment
from msbs.plant.model import PlantSettings
from msbs_bringup import bag_dof6_cmd
from msbs_bringup.processes import RunError
from msbs_bringup.replay_nodes import PACES, replay_nodes
from msbs_report.replay import (
    Recorded,
    Replayed,
    agreement,
    compare,
    gaps,
    load,
    replay,
    replay_settings,
)

HELP = "replay a bag's sensor samples into an estimator and controller, offline"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs replay`."""
    p.add_argument("bag", help="bag directory (msbs run --bag, or the recorder node)")
    p.add_argument("--preset", choices=PRESETS, help="default: the one whose target the bag has")
    p.add_argument(
        "--controller",
        choices=tuple(CONTROLLER_MODES),
        help="default: the one the bag was recorded with (estimator and compensation mode)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override any estimator or controller parameter (repeatable)",
    )
    p.add_argument(
        "--through-nodes",
        choices=PACES,
        metavar="PACE",
        help="also publish the samples to the estimator and controller nodes: "
        "lockstep (deterministic) or recorded (real time, the bag's pace)",
    )
    p.add_argument("--out", help="output directory (default: reports/replay-<bag name>)")
    p.add_argument("--no-plot", action="store_true", help="JSON only")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def plot(rec: Recorded, out: Replayed, path: Path, title: str) -> Path:
    """The figure of a replay against its recording (coil voltage, disturbance, their
    difference) saved at `path`; the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = PlantSettings.from_values(out.settings).control_period
    t = rec.k * dt
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    a1.plot(t, rec.voltage, color="0.5", lw=1.6, label="recorded")
    a1.plot(t, out.voltage, lw=0.7, label="replayed")
    a1.set_ylabel("coil voltage [V]")
    if not np.all(np.isnan(rec.f_d)):
        a2.plot(t, rec.f_d, "k", lw=1.0, label="true f_d (plant state)")
    a2.plot(t, rec.estimate, color="0.5", lw=1.6, label="recorded estimate")
    a2.plot(t, out.estimate, lw=0.7, label="replayed estimate")
    a2.set_ylabel("disturbance [N]")
    a3.plot(t, out.voltage - rec.voltage, lw=0.7, label="voltage")
    a3.set_ylabel("replayed - recorded [V]")
    a3.set_xlabel("time k T_s [s]")
    a1.set_title(title)
    for a in (a1, a2, a3):
        a.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _series(a: np.ndarray) -> list[float | None]:
    return [None if v != v else float(v) for v in a]  # NaN is not JSON


def run(args: argparse.Namespace) -> int:
    """Run `msbs replay`: the recorded samples through the estimator and controller cores
    (and, with --through-nodes, the nodes), compared with what was recorded; the exit code."""
    if bag_dof6_cmd.holds_dof6([args.bag]):
        return bag_dof6_cmd.replay(args)
    over: dict[str, object] = dict(parse_assignment(s) for s in args.set)
    try:
        rec = load(args.bag)
    except (bag.BagError, OSError) as exc:
        print(f"msbs replay: {exc}", file=sys.stderr)
        return 2
    values, notes = replay_settings(rec, args.preset, args.controller, over)
    warnings = gaps(rec)
    t0 = time.perf_counter()
    out = replay(rec, values)
    wall = time.perf_counter() - t0
    dest = Path(args.out) if args.out else Path("reports") / f"replay-{Path(args.bag).name}"
    if dest.exists() and not dest.is_dir():
        print(f"msbs replay: --out {dest} exists and is not a directory", file=sys.stderr)
        return 2
    dest.mkdir(parents=True, exist_ok=True)
    nodes: dict[str, object] | None = None
    if args.through_nodes:
        try:
            through, info = replay_nodes(rec, values, args.through_nodes, logs=dest)
        except RunError as exc:
            print(f"msbs replay: through the nodes: {exc}", file=sys.stderr)
            return 1
        nodes = {
            **info,
            "against_recorded": compare(rec, through),
            "against_offline_replay": agreement(through, out),
        }
    summary = _summary(rec, out, values, over, notes, warnings, wall, nodes)
    (dest / "replay.json").write_text(json.dumps(_document(summary, rec, out)) + "\n")
    made = [dest / "replay.json"]
    if not args.no_plot:
        made.append(
            plot(
                rec,
                out,
                dest / "replay.png",
                f"Replay of {rec.path.name}: {values['controller']} "
                f"({values['estimator']}) against the recording",
            )
        )
    if args.json:
        print(json.dumps(summary))
        return 0
    _print_summary(summary, values, notes, warnings, wall)
    if nodes is not None:
        _print_nodes(nodes, args.through_nodes)
    for m in made:
        print(f"wrote {m}")
    return 0


def _summary(
    rec: Recorded,
    out: Replayed,
    values: Mapping[str, object],
    over: Mapping[str, object],
    notes: list[str],
    warnings: list[str],
    wall: float,
    nodes: dict[str, object] | None,
) -> dict[str, object]:
    """The replay's summary (replay.json without the series; --json prints it)."""
    return {
        "bag": str(rec.path),
        "preset": values["preset"],
        "controller": values["controller"],
        "estimator": values["estimator"],
        "overrides": over,
        "inferred": notes,
        "steps": len(rec.k),
        "first_step": int(rec.k[0]),
        "last_step": int(rec.k[-1]),
        "steps_with_held_current": rec.current_held,
        "recorded_estimator": rec.estimator,
        "recorded_compensation": rec.mode,
        "warnings": warnings,
        "wall_s": wall,
        **compare(rec, out),
        "through_nodes": nodes,
    }


def _document(summary: dict[str, object], rec: Recorded, out: Replayed) -> dict[str, object]:
    """replay.json: the summary and every step, recorded and replayed."""
    return {
        **summary,
        "series": {
            "step": [int(v) for v in rec.k],
            "position": _series(rec.y),
            "current": _series(rec.current),
            "voltage_recorded": _series(rec.voltage),
            "voltage_replayed": _series(out.voltage),
            "current_reference_recorded": _series(rec.current_reference),
            "current_reference_replayed": _series(out.current_reference),
            "estimate_recorded": _series(rec.estimate),
            "estimate_replayed": _series(out.estimate),
            "f_d_true": _series(rec.f_d),
            "status_replayed": [int(v) for v in out.status],
        },
    }


def _print_summary(
    summary: Mapping[str, object],
    values: Mapping[str, object],
    notes: list[str],
    warnings: list[str],
    wall: float,
) -> None:
    """The replay in lines: what was inferred, the warnings, then per output how many
    steps match the recording and by how much the others differ."""
    for n in notes:
        print(f"inferred: {n}")
    for w in warnings:
        print(f"warning: {w}")
    print(
        f"replayed {summary['steps']} steps ({summary['first_step']}..{summary['last_step']})"
        f" through {values['controller']} (estimator {values['estimator']}) in {wall:.2f} s"
    )
    for key in ("voltage_V", "current_reference_A", "estimate_N"):
        c = cast("Mapping[str, Any]", summary[key])  # compare(): one dict per series
        if c["compared"]:
            print(
                f"  {key:<20} {c['exact']}/{c['compared']} exact, "
                f"max |diff| {c['max_abs_diff']:.3g}, rms {c['rms_diff']:.3g}"
            )
        else:
            print(f"  {key:<20} not in the bag")
    for name in ("recorded", "replayed"):
        if (e := summary.get(f"estimate_error_rms_N_{name}")) is not None:
            print(f"  estimate error against the true f_d, {name}: {e:.4f} N rms")


def _print_nodes(nodes: Mapping[str, object], pace: str) -> None:
    """The replay through the nodes against the offline one, and the send pace."""
    print(f"through the nodes ({pace}), against the offline replay:")
    against = cast("Mapping[str, Mapping[str, Any]]", nodes["against_offline_replay"])
    for key, c in against.items():  # agreement(): one dict per output
        print(f"  {key:<20} {c['exact']}/{c['compared']} exact, max |diff| {c['max_abs_diff']:.3g}")
    if "send_late_p99_ms" in nodes:
        print(
            f"  samples sent late by p50 {nodes['send_late_p50_ms']:.2f} ms, p99 "
            f"{nodes['send_late_p99_ms']:.2f} ms against the recorded pace"
        )
