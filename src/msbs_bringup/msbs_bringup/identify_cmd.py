r"""`msbs identify BAG`: coil L and R, force coefficient and moving mass from an excitation.

Record a run with the controller's excitation on and a known load, e.g.

    msbs run --lockstep --scenario square --controller pid --duration 10 \
        --set excitation=prbs --bag bags/ident
    msbs identify bags/ident

or let the simulator produce the data directly: `msbs identify --simulate`. The fits
(msbs.analysis.identify) take the applied voltage (/msbs/controller/command, clamped at
u_max), the measured current and position and the known load (/msbs/plant/state
disturbance) by sample index; the gains proposed follow the tuning rules of
docs/model.md, "The gains".
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from msbs.analysis.identify import Estimate, fit_coil, fit_rod, propose_gains
from msbs.control.dfcf import ControllerSettings
from msbs.loop.simulator import settings, simulate
from msbs.params import PRESETS, ParamError, parse_assignment
from msbs.plant.model import PlantSettings

HELP = "identify L, R, force coefficient and mass from a recorded excitation; propose gains"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `msbs identify`."""
    p.add_argument("bag", nargs="?", help="bag of a run with excitation on")
    p.add_argument(
        "--simulate",
        action="store_true",
        help="no bag: simulate the run (square load, PID, PRBS) and identify it",
    )
    p.add_argument(
        "--preset",
        default="paper-sim",
        choices=PRESETS,
        help="the model compared against and the tuning rules' reference",
    )
    p.add_argument("--duration", type=float, default=10.0, help="--simulate: seconds")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="--simulate: a parameter of the run (repeatable)",
    )
    p.add_argument("--accel-cutoff", type=float, default=40.0, help="low-pass of the rod fit [Hz]")
    p.add_argument("--json", action="store_true")


def bag_data(path: str, u_max: float) -> dict[str, np.ndarray]:
    """u, I, y, f by sample index 0..n-1 of a recorded run (every index present)."""
    import msbs_bag as bag

    topics = {
        "/msbs/controller/command": ("voltage",),
        "/msbs/coil/current": ("current",),
        "/msbs/ccd/position": ("position",),
        "/msbs/plant/state": ("disturbance",),
    }
    series = bag.read_series(Path(path), topics=set(topics))
    cols: dict[str, dict[int, float]] = {}
    for topic, (field,) in topics.items():
        if topic not in series:
            raise bag.BagReadError(f"bag {path}: no {topic} messages")
        s = series[topic]
        idx = s["step"] if "step" in s else s["sample_index"]
        ok = s["valid"] if "valid" in s else np.ones(len(idx), dtype=bool)
        cols[field] = {int(k): float(v) for k, v, g in zip(idx, s[field], ok, strict=True) if g}
    n = min(max(c) + 1 for c in cols.values())
    missing = {f: n - sum(1 for k in range(n) if k in c) for f, c in cols.items()}
    if any(missing.values()):
        raise bag.BagReadError(
            f"bag {path}: samples missing or invalid among steps 0..{n - 1}"
            f": {missing}; identification needs a complete record"
        )
    out = {f: np.array([c[k] for k in range(n)]) for f, c in cols.items()}
    return {
        "u": np.clip(out["voltage"], -u_max, u_max),
        "i": out["current"],
        "y": out["position"],
        "f": out["disturbance"],
    }


def sim_data(values: Mapping[str, object], duration: float) -> dict[str, np.ndarray]:
    """The series an identification reads (voltage clipped to u_max, measured current,
    position, true load) from a simulated run; ParamError if the run was unstable."""
    res = simulate(values, duration)
    if not res.stable:
        raise ParamError("the simulated identification run was not stable")
    u_max = PlantSettings.from_values(values).u_max
    return {
        "u": np.clip(res.voltage, -u_max, u_max),
        "i": np.asarray(res.current_measured),
        "y": np.asarray(res.y),
        "f": np.asarray(res.f_d),
    }


def identify(
    data: Mapping[str, np.ndarray], values: Mapping[str, object], accel_cutoff: float = 40.0
) -> dict[str, Estimate]:
    """The coil's R and L and the rod's kappa, g and m fitted to `data` (voltage, current,
    position, known load) at the control period of `values`."""
    plant = PlantSettings.from_values(values)
    dt = plant.control_period
    coil = fit_coil(data["u"], data["i"], dt, plant.resistance, plant.inductance)
    rod = fit_rod(data["y"], data["i"], data["f"], dt, values, accel_cutoff)
    return {**coil, **rod}


def run(args: argparse.Namespace) -> int:
    """Run `msbs identify`: fit the model to a bag or a simulated run and compare it with
    the preset; the exit code."""
    if bool(args.bag) == bool(args.simulate):
        raise ParamError("give a BAG or --simulate (one of them)")
    model = settings(args.preset, "none", "pid")
    plant = PlantSettings.from_values(model)
    if args.simulate:
        over = {"excitation": "prbs", **dict(parse_assignment(s) for s in args.set)}
        values = settings(args.preset, "square", "pid", over)
        data = sim_data(values, args.duration)
        source = (
            f"simulation ({args.duration:g} s, {values['excitation']} "
            f"{values['excitation_amplitude']:g} V, square load, sensor noise on)"
        )
    else:
        data = bag_data(args.bag, plant.u_max)
        source = f"bag {args.bag} ({len(data['u'])} samples)"
    ident = identify(data, model, args.accel_cutoff)
    gains = propose_gains(model, ident, model)
    g_model = ident["g"].value / ident["kappa"].value
    ref = {"R": plant.resistance, "L": plant.inductance, "g": g_model, "mass": plant.model.mass}
    if args.json:
        print(
            json.dumps(
                {
                    "source": source,
                    "identified": {k: [e.value, e.ci95] for k, e in ident.items()},
                    "model": ref,
                    "gains": gains,
                }
            )
        )
        return 0
    print(f"identified from {source}; model: preset {args.preset}")
    units = {"R": ("ohm", 1.0), "L": ("mH", 1e3), "g": ("N/A", 1.0), "mass": ("g", 1e3)}
    print("quantity   identified (95 % CI)          model        error")
    for k, (unit, sc) in units.items():
        e = ident[k]
        err = 100.0 * (e.value - ref[k]) / ref[k]
        print(f"{k:<8}   {e.text(unit, sc):<28}  {ref[k] * sc:.5g} {unit:<4}  {err:+.2f} %")
    print(
        f"(g at the mean position {ident['x_mean'].value:.4f} m; "
        f"current noise {ident['current_noise'].value * 1e3:.1f} mA rms)"
    )
    print(
        f"proposed gains (docs/model.md tuning: w_n {gains['w_n_rad_s']:.1f} rad/s, zeta "
        f"{gains['zeta']:.2f}, current loop {gains['w_c_rad_s']:.0f} rad/s, "
        f"{100 * gains['cancellation']:.0f} % cancellation):"
    )
    preset = ControllerSettings.from_values(model).values()
    for k in ("k_p", "k_i", "k_d", "k_c", "r_hat", "k_m"):
        print(f"  {k:<6} {gains[k]:9.4g}   (preset {float(preset[k]):g})")
    return 0
