"""`msbs report DIR` and `msbs replay DIR` on the bag of a 6-DOF run (`msbs run --dof 6
[--lockstep] --bag DIR`; docs/model-6dof.md Section 19). report_cmd and replay_cmd hand a
bag that holds the 6-DOF plant's states here (`holds_dof6`).

- report: per bag the per-axis table (x, y, z, roll, pitch, yaw: swing, largest and rms
  deviation after the first second, `msbs sim --dof 6`'s figures), each coil's voltage
  rms and peak, the estimated wrench per axis, per loop topic the messages the bag holds
  of those the nodes sent and how many it lacks, the run's verdict (held or how the rod
  was lost); <out>/metrics.json (name -> figures: `msbs sim --dof 6 --json`'s keys plus
  `coils`, `wrench`, `roll_axis`) and <out>/<name>.png (msbs_report.plots_dof6);
- replay: the recorded C1 poses and coil currents through the 6-DOF estimator and
  controller of the bag's values (and --set), compared output by output with the
  recorded commands and estimates (msbs_report.replay_dof6); replay.json and replay.png.

Exit codes as the one-axis commands': 0 reported, 1 an incomplete bag, 2 a bag that cannot
be read as a 6-DOF one (named: no such bag, a one-axis bag, no run record) or a refused
option.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msbs_bag as bag
from msbs.params import ParamError, parse_assignment
from msbs.sixdof.controller import AXES
from msbs_report.report import IncompleteBagError, run_names
from msbs_report.report_dof6 import is_dof6, load_dof6, report_metrics

__all__ = ["holds_dof6", "replay", "report"]


def holds_dof6(paths: list[str]) -> bool | None:
    """True when every bag is a 6-DOF one, False when none is (or one cannot be read:
    the one-axis path says why), None for a mix."""
    try:
        kinds = {is_dof6(p) for p in paths}
    except (bag.BagError, OSError):
        return False
    return None if len(kinds) > 1 else kinds.pop()


def _fmt(v: object) -> str:
    if v is None:
        return "n/a"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def format_report(name: str, m: Mapping[str, Any]) -> str:
    """One bag's figures as text: the case, the axes, the coils, the wrench, the verdict."""
    lines = [
        f"{name}: 6 DOF, {m['preset']}, {m['scenario']}, {m['controller']}, "
        f"{m['steps']} steps ({m['mode']})"
    ]
    lines.append("axis   unit     swing   max_dev   rms_dev  held  coil  voltage_rms_V")
    rows = {**m["axes"], "roll": m["roll_axis"]}
    for axis in ("x", "y", "z", "roll", "pitch", "yaw"):
        e = rows[axis]
        unit = "mm" if "swing_mm" in e else "mrad"
        held = e.get("held_in_gap", "free")
        cells = [e[f"swing_{unit}"], e[f"max_dev_{unit}"], e[f"rms_dev_{unit}"]]
        lines.append(
            f"{axis:<6} {unit:<5}"
            + "".join(f"{_fmt(c):>10}" for c in cells)
            + f"{_fmt(held):>6}{_fmt(e.get('coil', '')):>6}{_fmt(e.get('voltage_rms_V', '')):>15}"
        )
    lines.append("coil  voltage_rms_V  voltage_max_V  saturated")
    for c in m["coils"]:
        lines.append(
            f"{c['coil']:>4}  {_fmt(c['voltage_rms_V']):>13}  "
            f"{_fmt(c['voltage_max_V']):>13}  {_fmt(c['saturated_fraction']):>9}"
        )
    lines.append("wrench  estimated      final   peak_abs  load_peak  error_rms")
    for axis in AXES:
        w = m["wrench"][axis]
        row = "".join(
            f"{_fmt(w[k]):>11}" for k in ("final", "peak_abs", "load_peak_abs", "error_rms")
        )
        lines.append(f"{axis:<6}  {_fmt(w['estimated']):>9}{row} [{w['unit']}]")
    for topic, r in (m.get("recording") or {}).items():  # the bag against what was sent
        lines.append(
            f"recorded {topic}: {r['recorded']} of {_fmt(r['sent'])} sent, "
            f"{_fmt(r['lacking'])} lacking"
        )
    lost = m.get("lost")
    lines.append(f"verdict: {name}: " + ("held" if lost is None else f"LOST: {lost}"))
    return "\n".join(lines)


def report(args: argparse.Namespace) -> int:
    """`msbs report` on 6-DOF bags (module docstring); the exit code."""
    if getattr(args, "allow_incomplete", False):
        print("msbs report: --allow-incomplete is not offered for 6-DOF bags yet", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"msbs report: --out {out} exists and is not a directory", file=sys.stderr)
        return 2
    try:
        runs = [
            load_dof6(b, n, args.duration)
            for b, n in zip(args.bags, run_names(args.bags), strict=True)
        ]
    except IncompleteBagError as exc:
        print(f"msbs report: {exc}", file=sys.stderr)
        return 1
    except (bag.BagError, OSError) as exc:
        print(f"msbs report: {exc}", file=sys.stderr)
        return 2
    from msbs_report.plots_dof6 import figure_dof6  # matplotlib: only when drawing

    out.mkdir(parents=True, exist_ok=True)
    table = {r.name: report_metrics(r) for r in runs}
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    for r in runs:
        print(format_report(r.name, table[r.name]))
        png = out / (r.name.replace("/", "_") + ".png")
        print(f"wrote {figure_dof6(r.result, r.estimated, png, f'{r.name}: 6 DOF')}")
    print(f"wrote {out / 'metrics.json'}")
    return 0


def replay(args: argparse.Namespace) -> int:
    """`msbs replay` on a 6-DOF bag (module docstring); the exit code."""
    from msbs_report.replay_dof6 import COMPARED, replay_dof6

    refused = [
        o
        for o, d in (
            ("--preset", "preset"),
            ("--controller", "controller"),
            ("--through-nodes", "through_nodes"),
        )
        if getattr(args, d, None)
    ]
    if refused:
        print(
            f"msbs replay: {', '.join(refused)} not offered for a 6-DOF bag yet (the bag's "
            "values are replayed; --set changes them)",
            file=sys.stderr,
        )
        return 2
    try:
        over: dict[str, object] = dict(parse_assignment(s) for s in args.set)
        summary, replayed, recorded = replay_dof6(args.bag, over)
    except IncompleteBagError as exc:
        print(f"msbs replay: {exc}", file=sys.stderr)
        return 1
    except (bag.BagError, OSError, ParamError) as exc:
        print(f"msbs replay: {exc}", file=sys.stderr)
        return 2
    dest = Path(args.out) if args.out else Path("reports") / f"replay-{Path(args.bag).name}"
    if dest.exists() and not dest.is_dir():
        print(f"msbs replay: --out {dest} exists and is not a directory", file=sys.stderr)
        return 2
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "replay.json").write_text(json.dumps(summary, indent=1) + "\n")
    made = [dest / "replay.json"]
    if not args.no_plot:
        from msbs_report.plots_dof6 import replay_figure_dof6

        png = dest / "replay.png"
        made.append(replay_figure_dof6(replayed, recorded, _period(args.bag), png))
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"replayed {summary['steps']} steps of {args.bag} (6 DOF) in {summary['wall_s']:.2f} s")
    for name, _t, _f in COMPARED:
        c = summary[name]
        assert isinstance(c, dict)
        print(
            f"  {name:<20} {c['exact']}/{c['compared']} exact, max |diff| "
            f"{_fmt(c['max_abs_diff'])}, rms {_fmt(c['rms_diff'])}"
        )
    print(f"  largest difference: {_fmt(summary['max_abs_diff'])}")
    for m in made:
        print(f"wrote {m}")
    return 0


def _period(path: str) -> float:
    """The bag's control period [s] (its run record)."""
    from msbs_report.report_dof6 import run_record

    values = run_record(path)[0]["values"]
    assert isinstance(values, dict)
    return float(values["control_period"])
