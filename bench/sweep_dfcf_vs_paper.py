"""Why our DFCF beats the paper's: one modelling assumption at a time, swept offline.

The demo's DFCF takes 82 % off the PID's swing on the 0.3 N square load (the paper: 22
-> 10 mm, 55 %) and 84 % off its maximum deviation on the rig's 0.098 N step (the paper:
5.63 -> 4.7 mm, 16.5 %). This script varies each candidate the paper leaves open, the
others at their preset's default, and prints for every value the PID's and the DFCF's
figure (10 s `msbs sim` runs, the demo's length; the reduction is against the PID with
the same value) and, on paper-sim, the k_m at which the linearised loop diverges
(msbs.loop.stability; the paper's Fig. 8: between 100 and 105 V/N). A candidate
explains the gap if it gives the paper's reduction without losing the paper's other
figures (the PID's swing, Fig. 8's divergence, the random load's 43 %).

Candidates: the coil's inductance (assumed: the paper gives none), the sensor (CCD
noise, quantisation and latency, the current sensor's noise), the TD's parameters (r0,
h0, the acceleration filter), the gains (k_m, k_c: the paper gives none), the load's
shape (edges ramped over a rise time, the random load's hold) and a plant that differs
from the model the estimator and controller carry (the rod's remanence and mass).

    scripts/in-env python bench/sweep_dfcf_vs_paper.py            # every candidate, ~3 min
    scripts/in-env python bench/sweep_dfcf_vs_paper.py --only inductance k_c

Not part of `make bench` (it measures the model, not the machine); docs/demo.md has its
table and what it found. Writes bench/results/sweep_dfcf_vs_paper.json.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from common import write

from msbs.analysis.metrics import reduction
from msbs.loop.simulator import settings, simulate
from msbs.loop.stability import ClosedLoop
from msbs.plant.disturbance import DisturbanceSettings, Profile, make_profile

DURATION_S = 10.0  # the paper's figures, and the demo's cases
# (preset, scenario, the table's metric, the paper's PID and DFCF figures [mm])
LOADS = {
    "square": ("paper-sim", "square", "swing_mm", 22.0, 10.0),
    "random": ("paper-sim", "random", "swing_mm", 7.0, 4.0),
    "rig-step": ("rig", "step", "max_dev_mm", 5.63, 4.7),
}


@dataclass(frozen=True)
class Candidate:
    """One assumption and its values: `param` [its unit] swept over `values` (per load,
    "*" for every load), with `pair` set beside it. kind: sets, a model parameter (the
    plant and the model the estimator and the controller carry alike); plant, the true
    plant's only (a model error); ramp, the load's edges ramped over `param` seconds."""

    name: str
    param: str
    what: str
    values: Mapping[str, Sequence[float]]
    kind: str = "sets"
    loads: tuple[str, ...] = ("square", "rig-step")
    pair: Mapping[str, object] = field(default_factory=dict)

    def values_for(self, load: str) -> Sequence[float]:
        """The values swept on `load` (none: the candidate is not tried there)."""
        return self.values.get(load, self.values.get("*", ()))


def _c(name: str, what: str, values: Mapping[str, Sequence[float]], **kw: object) -> Candidate:
    """A candidate that sweeps the parameter it is named after."""
    return Candidate(name, name, what, values, **kw)  # type: ignore[arg-type]


CANDIDATES = (
    _c(
        "inductance",
        "coil inductance L [H] (assumed: 48 mH paper-sim, 10 mH rig)",
        {"square": (0.01, 0.048, 0.1, 0.13, 0.2), "rig-step": (0.005, 0.01, 0.02, 0.048)},
    ),
    Candidate(
        "L, k_c = 4",
        "inductance",
        "L [H] with k_c = 4 V/A (keeps the Fig. 8 divergence near 100 V/N)",
        {"square": (0.1, 0.12, 0.13, 0.15), "random": (0.048, 0.13)},
        loads=("square", "random"),
        pair={"k_c": 4.0},
    ),
    Candidate(
        "L, random",
        "inductance",
        "the random load with the coil that fits the square",
        {"random": (0.048, 0.13)},
        loads=("random",),
    ),
    _c("ccd_noise", "CCD noise [m rms] (2 um)", {"*": (0.0, 2e-6, 1e-5, 3e-5)}),
    _c("ccd_resolution", "CCD quantisation [m] (2.5 um)", {"*": (0.0, 2.5e-6, 2.44e-5, 1e-4)}),
    _c("ccd_latency", "CCD latency [samples] (0)", {"*": (0, 1, 2, 3, 4)}),
    _c("current_noise", "current sensor noise [A rms] (0.01)", {"*": (0.0, 0.1, 0.5)}),
    _c("r0", "TD speed factor r0 [m/s^2] (2000)", {"*": (3.0, 10.0, 100.0, 2000.0, 1e5)}),
    _c("h0_factor", "TD filter factor n0 (1)", {"*": (1.0, 2.0, 5.0)}),
    _c("accel_cutoff", "TD acceleration low-pass [Hz] (5)", {"*": (2.0, 3.0, 5.0, 10.0)}),
    _c(
        "k_m",
        "DFCF gain k_m [V/N] (90 paper-sim, 22 rig; the paper gives the rig's none)",
        {"square": (50.0, 60.0, 70.0, 80.0, 90.0), "rig-step": (3.5, 5.0, 10.0, 15.0, 22.0)},
    ),
    _c(
        "k_c",
        "current-loop gain k_c [V/A] (4.5 paper-sim, 1 rig; the paper gives none)",
        {"square": (3.5, 4.0, 4.5, 6.0, 9.0), "rig-step": (1.0, 2.0, 4.5, 6.0)},
    ),
    Candidate(
        "ramp", "rise", "load edges ramped over [s] (0)", {"*": (0.0, 0.02, 0.05, 0.1)}, "ramp"
    ),
    _c(
        "disturbance_hold",
        "random load: a new value every [s] (5 ms, assumed)",
        {"random": (0.005, 0.02, 0.05)},
        loads=("random",),
    ),
    _c(
        "remanence",
        "the true rod's remanence [T], the model's 0.6 T (a force-law error)",
        {"*": (0.48, 0.6, 0.72)},
        kind="plant",
    ),
    _c(
        "mass",
        "the true mass [kg], the model's 0.071 / 0.078 kg",
        {"square": (0.0568, 0.071, 0.0852), "rig-step": (0.0624, 0.078, 0.0936)},
        kind="plant",
    ),
)


def ramped(d: DisturbanceSettings, rise: float) -> Profile:
    """The step or the square of `d` with every edge a linear ramp of `rise` seconds
    (rise 0: the profile itself)."""
    base = make_profile(d)
    if rise <= 0.0:
        return base
    amp, start, period = d.disturbance_amplitude, d.disturbance_start, d.disturbance_period
    on = d.disturbance_duty * period
    square = d.disturbance == "square"

    def f(t: float) -> float:
        if t < start:
            return 0.0
        phase = (t - start) % period if square else t - start
        if not square or phase < on:
            return amp * min(1.0, phase / rise)
        return amp * max(0.0, 1.0 - (phase - on) / rise)

    return f


def run(load: str, c: Candidate, value: float) -> tuple[float, float, float | None, bool]:
    """(the PID's and the DFCF's figure [mm], the linearised divergence k_m [V/N] or
    None, whether the DFCF held the rod in the gap) for one value."""
    preset, scenario, metric, _p, _d = LOADS[load]
    figs = []
    held = True
    over: dict[str, object] = dict(c.pair)
    if c.kind == "sets":
        over[c.param] = value
    for controller in ("pid", "dfcf"):
        values = settings(preset, scenario, controller, over)
        plant = (
            settings(preset, scenario, controller, {**over, c.param: value})
            if c.kind == "plant"
            else None
        )
        profile = (
            ramped(DisturbanceSettings.from_values(values), value) if c.kind == "ramp" else None
        )
        m = simulate(values, DURATION_S, plant_values=plant, profile=profile).metrics()
        figs.append(float(m[metric]))  # type: ignore[arg-type]
        held = bool(m["held_in_gap"])
    diverge = divergence(preset, over) if preset == "paper-sim" and c.kind == "sets" else None
    return figs[0], figs[1], diverge, held


def divergence(preset: str, over: Mapping[str, object]) -> float:
    """The smallest k_m [V/N] whose linearised loop is unstable (bisection to 0.1 V/N;
    inf if none below 400, 0 if k_m = 0 already is)."""

    def stable(km: float) -> bool:
        loop = ClosedLoop.from_values(settings(preset, "square", "dfcf", {**over, "k_m": km}))
        return loop.spectral_radius() < 1.0

    lo, hi = 0.0, 400.0
    if not stable(lo):
        return 0.0
    if stable(hi):
        return math.inf
    while hi - lo > 0.1:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="+", metavar="NAME", help="these candidates only")
    args = ap.parse_args()
    chosen = [c for c in CANDIDATES if not args.only or c.name in args.only]
    if not chosen:
        raise SystemExit(f"--only: none of {', '.join(c.name for c in CANDIDATES)}")
    out: dict[str, object] = {}
    print(f"DFCF against the PID, {DURATION_S:g} s runs (msbs sim), one assumption at a time")
    for load in LOADS:
        _pre, _sc, metric, p_pid, p_dfcf = LOADS[load]
        print(
            f"\n{load} ({metric}): paper PID {p_pid:g} -> DFCF {p_dfcf:g} mm, "
            f"{100 * reduction(p_pid, p_dfcf):.1f} %"
        )
        print(
            f"  {'candidate':<17} {'value':>9} {'PID':>8} {'DFCF':>8} {'reduction':>10} "
            f"{'diverges at':>12}"
        )
        for c in chosen:
            if load not in c.loads:
                continue
            for v in c.values_for(load):
                pid, dfcf, div, held = run(load, c, v)
                red = reduction(pid, dfcf)
                div_text = "" if div is None else f"{div:.1f} V/N"
                print(
                    f"  {c.name:<17} {v:>9g} {pid:8.2f} {dfcf:8.2f} {100 * red:9.1f} % "
                    f"{div_text:>12}" + ("" if held else "  (left the gap)"),
                    flush=True,
                )
                out[f"{load}/{c.name}/{c.param}={v:g}"] = {
                    "what": c.what,
                    "pair": dict(c.pair),
                    "pid_mm": pid,
                    "dfcf_mm": dfcf,
                    "reduction": red,
                    "diverges_at_k_m": div,
                    "held_in_gap": held,
                }
    write("sweep_dfcf_vs_paper", out)


if __name__ == "__main__":
    main()
