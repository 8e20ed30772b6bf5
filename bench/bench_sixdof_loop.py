"""The offline 6-DOF loop's numbers (issue 24, stage 2; docs/model-6dof.md Section 13): per
preset and scenario, the real-time factor of `simulate_6dof` (wall clock and CPU, the whole
call and the loop alone), each block's CPU per 2 kHz cycle, and the figures of merit: the x
swing against the one-axis loop's on the square load, the y-step and pitch-step swings,
cond(K) over the run, the spectral radii. Prints a table; writes
bench/results/sixdof_loop.json.

    scripts/in-env python bench/bench_sixdof_loop.py [--duration 10] [--preset paper-sim]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from common import write

from msbs.estimation.estimators import EstimatorSettings
from msbs.loop.simulator import settings, simulate
from msbs.params import PRESETS
from msbs.sixdof.control_params import SIXDOF_ESTIMATE_AXES
from msbs.sixdof.controller import SixDofController, SixDofControllerSettings
from msbs.sixdof.estimation import SixDofEstimator
from msbs.sixdof.loads import Loads, LoadSettings
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.sensor import (
    CoilCurrentSensor,
    CoilCurrentSettings,
    PoseSensor,
    PoseSensorSettings,
)
from msbs.sixdof.simulator import SIXDOF_SCENARIOS, settings_6dof, simulate_6dof
from msbs.sixdof.table import WrenchTableSettings


def blocks_cpu_us(values: dict[str, object], steps: int) -> dict[str, float]:
    """Each block's time per cycle [us] in the loop's own order (simulate_6dof's), after a
    second's warm-up: what each would cost as a node of the stage-3 graph, less its ROS."""
    ps = SixDofSettings.from_values(values)
    cs = SixDofControllerSettings.from_values(values)
    plant = LoopPlant(ps, table_settings=WrenchTableSettings.from_values(values))
    ctl = SixDofController(cs, plant.table)
    est = SixDofEstimator(
        EstimatorSettings.from_values(values),
        cs.model,
        ctl.table,
        SIXDOF_ESTIMATE_AXES[cs.estimate_axes],
    )
    c1 = PoseSensor(PoseSensorSettings.from_values(values))
    amp = CoilCurrentSensor(CoilCurrentSettings.from_values(values))
    loads = Loads(LoadSettings.from_values(values))
    plant.reset(np.array([ps.x0, 0.0, 0.0]))
    pc = time.perf_counter_ns
    names = ("sensors", "controller", "estimator", "loads", "plant")
    acc = dict.fromkeys(names, 0)
    f_hat = [0.0] * 5
    warm = round(1.0 / ps.control_period)
    for k in range(warm + steps):
        t0 = pc()
        y, y_ok = c1.sample(plant.pose)
        i_m, i_ok = amp.sample(plant.currents)
        t1 = pc()
        cmd = ctl.update(y, i_m, f_hat, y_ok, i_ok)
        t2 = pc()
        f_hat = est.update(y, i_m, y_ok, i_ok)
        t3 = pc()
        f_ext, tau_ext, _ = loads.at(k * ps.control_period, lambda: plant.axis)
        t4 = pc()
        plant.step(cmd.voltages, f_ext, tau_ext)
        t5 = pc()
        if k >= warm:
            for name, dt in zip(names, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                acc[name] += dt
    return {name: acc[name] / steps / 1e3 for name in names}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--preset", choices=PRESETS, action="append", help="default: both")
    args = ap.parse_args()
    print(f"load average (1 min) before the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    out: dict[str, object] = {"duration_s": args.duration}
    for preset in args.preset or PRESETS:
        rows: dict[str, object] = {}
        print(f"\n{preset}, {args.duration:g} s per run")
        print(
            f"  {'scenario':11s} {'RT wall':>8s} {'RT cpu':>7s} {'loop us/step':>12s} "
            f"{'x swing mm':>10s} {'y swing um':>10s} {'pitch mrad':>10s} {'cond max':>8s} "
            f"{'rho':>9s}"
        )
        for scenario in SIXDOF_SCENARIOS:
            values = settings_6dof(preset, scenario, "dfcf")
            w0, c0 = time.perf_counter(), time.process_time()
            res = simulate_6dof(values, args.duration)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            m = res.metrics()
            ax = m["axes"]
            steps = len(res.t)
            row = {
                "real_time_factor_wall": args.duration / wall,
                "real_time_factor_cpu": args.duration / cpu,
                "loop_real_time_factor_wall": m["real_time_factor"],
                "loop_wall_us_per_step": res.wall_s / steps * 1e6,
                "metrics": m,
            }
            if scenario == "square":
                one = simulate(settings(preset, "square", "dfcf"), args.duration).metrics()
                row["one_axis_swing_mm"] = one["swing_mm"]
                row["x_swing_ratio"] = float(m["swing_mm"]) / float(one["swing_mm"])  # type: ignore[arg-type]
            rows[scenario] = row
            print(
                f"  {scenario:11s} {row['real_time_factor_wall']:8.1f} "
                f"{row['real_time_factor_cpu']:7.1f} {row['loop_wall_us_per_step']:12.1f} "
                f"{ax['x']['swing_mm']:10.4f} {ax['y']['swing_mm'] * 1e3:10.2f} "
                f"{ax['pitch']['swing_mrad']:10.3f} {m['condition_number_max']:8.3f} "
                f"{m['spectral_radius']:9.6f}"
            )
        sq = rows["square"]
        assert isinstance(sq, dict)
        print(
            f"  square x swing {sq['metrics']['swing_mm']:.4f} mm against the one-axis loop's "
            f"{sq['one_axis_swing_mm']:.4f} mm: ratio {sq['x_swing_ratio']:.4f}"
        )
        cpu = blocks_cpu_us(settings_6dof(preset, "square", "dfcf"), 4000)
        rows["block_us_per_cycle"] = cpu
        print(
            "  per 2 kHz cycle (us): "
            + ", ".join(f"{k} {v:.1f}" for k, v in cpu.items())
            + f"; sum {sum(cpu.values()):.1f}"
        )
        out[preset] = rows
    write("sixdof_loop", out)


if __name__ == "__main__":
    main()
