"""`msbs calibrate`: fit the force coefficient g(x) to known static loads, as a tunnel does.

In simulation: the loop (LESO controller, which holds any load at the target) is run
once per (position, load) with a known load ramped on over 0.3 s; over the last
`--average` seconds the rod is at rest (checked), so the mean measured position and
current give one point F = g(x) I. The plant may differ from the model the estimator
carries (`--plant-set NAME=VALUE`), which is what a calibration is for. From a rig
bag: `--bag DIR --loads LOADS.yaml`, where the YAML lists the load windows of the run:

    loads:                      # force_N > 0 pushes towards coil 0, as f_d
      - {start_s: 2.0, end_s: 4.0, force_N: 0.49}
      - {start_s: 6.0, end_s: 8.0, force_N: 0.98}

(times from the bag's first plant state; means of /msbs/ccd/position and
/msbs/coil/current over each window). The fit (msbs.plant.calibration.fit_points) is
printed next to the paper's Table 1 and written to `--out`, which the estimator and the
balance load with `calibration_file:=PATH`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from msbs.control.double_loop import Gains
from msbs.loop.simulator import ALL_PARAMS, settings, simulate
from msbs.params import PRESETS, ParamError, parse_assignment
from msbs.plant.calibration import Calibration, CalibrationError, fit_points, save
from msbs.plant.force import ForceLaw, PlantModel
from msbs.plant.model import PlantSettings

HELP = "fit g(x) to known static loads (simulation or a rig bag) and write a calibration file"
TABLE1_A = (10.0, 20.0, 30.0, 40.0, 50.0)
TABLE1_N = (0.42, 0.78, 1.1, 1.48, 2.1)  # the paper's Table 1, measured on the rig
RAMP_S = 0.3  # a load is put on gently, as a weight is: a step of 2 N throws the rod


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs calibrate`."""
    p.add_argument("--preset", default="paper-sim", choices=PRESETS)
    p.add_argument("--out", default="calibration.yaml", help="calibration file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument(
        "--positions", help="comma-separated positions [m] (default: target, +-5 and +-10 mm)"
    )
    p.add_argument(
        "--loads",
        help="simulation: comma-separated static loads [N] (default "
        "+-20 ... 95 %% of i_max at the target, Table 1's 10-50 A); with --bag: "
        "the loads YAML",
    )
    p.add_argument("--bag", help="read a rig run instead of simulating (needs --loads YAML)")
    p.add_argument("--settle", type=float, default=1.5, help="seconds from a load to rest")
    p.add_argument("--average", type=float, default=0.5, help="seconds averaged at rest")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="parameter of the model the estimator carries (repeatable)",
    )
    p.add_argument(
        "--plant-set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="simulation: the true plant differs from the model in this "
        "parameter (e.g. remanence=0.66) (repeatable)",
    )


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ParamError(f"{what}={text!r}: expected comma-separated numbers") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ParamError(f"{what}={text!r}: expected finite numbers")
    return vals


def _ramp(load: float) -> Callable[[float], float]:
    """The load profile of one static point: `load` N, ramped in over RAMP_S from 0.1 s."""
    return lambda t: load * min(max((t - 0.1) / RAMP_S, 0.0), 1.0)


def simulated_points(
    values: Mapping[str, object],
    plant_values: Mapping[str, object],
    positions: Sequence[float],
    loads: Sequence[float],
    settle: float = 1.5,
    average: float = 0.5,
) -> list[tuple[float, float, float]]:
    """(mean measured x, mean measured I, applied load) per static load and position."""
    dt = PlantSettings.from_values(values).control_period
    n_avg = round(average / dt)
    plant = PlantSettings.from_values(plant_values)
    i_lim = 0.98 * plant.i_max
    m = plant.model.mass
    points = []
    for x in positions:
        for f in loads:
            v = dict(values, target=x, x0=x)
            pv = dict(plant_values, target=x, x0=x)
            res = simulate(v, 0.1 + settle + average, plant_values=pv, profile=_ramp(f))
            if not res.stable or len(res.t) < n_avg:
                raise ParamError(
                    f"calibration load {f:g} N at x = {x:g} m: the loop did not "
                    "hold it (lower the load or move the position)"
                )
            y = np.asarray(res.y[-n_avg:])
            i = np.asarray(res.current_measured[-n_avg:])
            # F = g I needs x'' = 0: the inertial force of the window's fitted curvature
            # under 1e-4 of the load (a slow drift at constant speed is harmless), and
            # the mean current off its limit (a load the coil cannot hold).
            inertia = m * abs(2.0 * np.polyfit(np.arange(n_avg) * dt, y, 2)[0])
            if inertia > 1e-4 * max(abs(f), 0.01) or abs(np.mean(i)) >= i_lim:
                raise ParamError(
                    f"calibration load {f:g} N at x = {x:g} m: the rod is not at rest "
                    f"(m x'' = {inertia * 1e3:.3g} mN, current {np.mean(i):.1f} A of "
                    f"{plant_values['i_max']} A); lower the load or lengthen --settle"
                )
            points.append((float(np.mean(y)), float(np.mean(i)), f))
    return points


def bag_points(path: str, loads_yaml: str) -> list[tuple[float, float, float]]:
    """(mean x, mean I, load) per load window of a recorded run."""
    import yaml

    import msbs_bag as bag

    try:
        doc = yaml.safe_load(Path(loads_yaml).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParamError(f"--loads {loads_yaml}: not readable as YAML ({exc})") from None
    windows = doc.get("loads") if isinstance(doc, dict) else None
    if not isinstance(windows, list) or not windows:
        raise ParamError(
            f"--loads {loads_yaml}: needs a non-empty list 'loads' of {{start_s, end_s, force_N}}"
        )
    series = bag.read_series(
        path, topics={"/msbs/plant/state", "/msbs/ccd/position", "/msbs/coil/current"}
    )
    for topic in ("/msbs/plant/state", "/msbs/ccd/position", "/msbs/coil/current"):
        if topic not in series:
            raise bag.BagReadError(f"bag {path}: no {topic} messages")
    t0 = int(np.min(series["/msbs/plant/state"]["stamp_ns"]))
    pos, cur = series["/msbs/ccd/position"], series["/msbs/coil/current"]
    points = []
    for j, w in enumerate(windows):
        try:
            a, b, f = float(w["start_s"]), float(w["end_s"]), float(w["force_N"])
        except (KeyError, TypeError, ValueError):
            raise ParamError(
                f"--loads {loads_yaml}: load {j} needs numbers start_s, end_s, force_N, got {w!r}"
            ) from None
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(f) and a < b):
            raise ParamError(f"--loads {loads_yaml}: load {j}: need finite start_s < end_s")
        means = []
        for s, key in ((pos, "position"), (cur, "current")):
            t = (s["stamp_ns"].astype(np.int64) - t0) * 1e-9
            m = (t >= a) & (t < b) & s["valid"] & np.isfinite(s[key])
            if not np.any(m):
                raise ParamError(
                    f"--loads {loads_yaml}: load {j} ({a:g}-{b:g} s) holds no "
                    f"valid {key} sample in bag {path}"
                )
            means.append(float(np.mean(s[key][m])))
        points.append((means[0], means[1], f))
    return points


def format_calibration(cal: Calibration, model: Mapping[str, object], x_table: float) -> str:
    """The fitted g(x) at the calibrated positions and Table 1 at `x_table`."""
    from msbs.plant.calibration import CalibratedLaw

    nominal = ForceLaw(PlantModel.from_values(model))
    law = CalibratedLaw(PlantModel.from_values(model), cal)
    lines = ["position [m]   g model [N/A]   g calibrated [N/A]   ratio   loads"]
    groups: dict[float, list[float]] = {}
    for x, _i, _f in cal.points:  # positions as held, to the millimetre
        groups.setdefault(round(x, 3), []).append(x)
    for xs in groups.values():
        x = float(np.mean(xs))
        lines.append(
            f"{x:12.5f}   {nominal.gain(x):13.5f}   {law.gain(x):18.5f}   "
            f"{law.gain(x) / nominal.gain(x):5.4f}   {len(xs)}"
        )
    c = cal.correction
    ci = cal.correction_ci
    lines.append(
        f"r(x) = {c[0]:.5f} (+-{ci[0]:.5f}) + {c[1]:.4g} (+-{ci[1]:.2g}) (x - "
        f"{cal.x_ref:.4f}) + {c[2]:.4g} (+-{ci[2]:.2g}) (x - {cal.x_ref:.4f})^2; "
        f"current term c = {cal.current_quadratic:.3g} +- "
        f"{cal.current_quadratic_ci:.2g} N/A^2"
        + (
            " (not fitted: too few load levels)"
            if not cal.current_fitted
            else " (not significant)"
            if abs(cal.current_quadratic) <= cal.current_quadratic_ci
            else " (SIGNIFICANT: not applied)"
        )
        + f"; residual {cal.residual_rms * 1e3:.3f} mN rms"
    )
    lines.append(
        f"Table 1 at x = {x_table:.4f} m: current [A] | calibrated [N] | model [N] | paper, rig [N]"
    )
    for amp, paper in zip(TABLE1_A, TABLE1_N, strict=True):
        lines.append(
            f"  {amp:4.0f} | {abs(law.gain(x_table)) * amp:6.3f} | "
            f"{abs(nominal.gain(x_table)) * amp:6.3f} | {paper:.2f}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run `msbs calibrate`: fit g(x) to a simulated or recorded static test and write the
    calibration file; the exit code (2 when --out exists without --overwrite)."""
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        print(
            f"msbs calibrate: --out {out} exists; give --overwrite to replace it", file=sys.stderr
        )
        return 2
    model = dict(parse_assignment(s) for s in args.set)
    values = settings(args.preset, "none", "leso", model)
    if values["calibration_file"]:
        raise ParamError("calibrate fits the model's own g(x): leave calibration_file empty")
    target = Gains.from_values(values).target
    if args.bag:
        if not args.loads:
            raise ParamError("--bag needs --loads LOADS.yaml (the known load windows)")
        points = bag_points(args.bag, args.loads)
        source = f"bag {args.bag}, loads {args.loads}"
    else:
        plant_over = dict(parse_assignment(s) for s in args.plant_set)
        for name in plant_over:
            ALL_PARAMS[name]  # unknown names are refused with the known ones
        plant_values = settings(args.preset, "none", "leso", {**model, **plant_over})
        positions = (
            _floats(args.positions, "--positions")
            if args.positions
            else [target + d for d in (-0.01, -0.005, 0.0, 0.005, 0.01)]
        )
        # Default loads: the currents of Table 1 (10-50 A) as far as the coil can hold
        # them, 20 to 95 % of i_max at the target, both signs.
        g_target = ForceLaw(PlantModel.from_values(values)).gain(target)
        full = PlantSettings.from_values(plant_values).i_max * abs(g_target)
        loads = (
            _floats(args.loads, "--loads")
            if args.loads
            else [round(s * a * full, 3) for a in (0.2, 0.4, 0.6, 0.8, 0.95) for s in (1.0, -1.0)]
        )
        points = simulated_points(values, plant_values, positions, loads, args.settle, args.average)
        source = "simulation" + (f", plant {', '.join(args.plant_set)}" if args.plant_set else "")
    try:
        cal = fit_points(points, values)
    except CalibrationError as exc:
        raise ParamError(str(exc)) from None
    cal.source = source
    cal.preset = args.preset
    print(f"calibration from {len(points)} static loads ({source})")
    print(format_calibration(cal, values, target))
    save(cal, out)
    print(f"wrote {out}  (use: --set calibration_file={out} / -p calibration_file:={out})")
    return 0
