"""The offline 6-DOF loop's numbers (issue 24, stages 2-3a; docs/model-6dof.md Section 13):
per preset and scenario, the real-time factor of `simulate_6dof` (wall clock and CPU, the
whole call and the loop alone), each block's CPU per 2 kHz cycle (the halves of
msbs.sixdof.step's period), the figures of merit (the x swing against the one-axis loop's
on the square load, the y-step and pitch-step swings, cond(K) over the run, the spectral
radii), and `msbs sim --dof 6` itself as a user runs it: "x real time" of the command in a
process of its own (interpreter, imports, the K nodes, the loop and its check) and of its
loop alone, on CPU and wall time, beside the machine's load. Prints a table; writes
bench/results/sixdof_loop.json.

    scripts/in-env python bench/bench_sixdof_loop.py [--duration 10] [--preset paper-sim]
        [--command-runs 3]

Real-time factors are simulated seconds per second. CPU time is the figure that compares
across runs on a shared machine (wall time also counts the other processes' turns); the
load average printed beside them says how shared it was.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
from common import write

from msbs.loop.simulator import settings, simulate
from msbs.params import PRESETS
from msbs.sixdof.simulator import (
    SIXDOF_OFFLINE_SCENARIOS,
    SIXDOF_SCENARIOS,
    settings_6dof,
    simulate_6dof,
)
from msbs.sixdof.step import SixDofLoop

# Issue 24's target: `msbs sim --dof 6` at least 10x real time (the whole command).
TARGET = 10.0


def blocks_cpu_us(values: dict[str, object], steps: int) -> dict[str, float]:
    """Each block's CPU per cycle [us] in the loop's own order (msbs.sixdof.step: C1 and the
    current sensors, the controller, the estimator, the loads, the plant), after a second's
    warm-up, timed on the thread's CPU clock (the median cycle, less the clock's own cost):
    what each would cost as a node of the stage-3 graph, less its ROS."""
    loop = SixDofLoop.from_values(values)
    side, plant = loop.plant_side, loop.plant
    ctl, est = loop.controls.controller, loop.controls.estimator
    assert loop.loads is not None
    axes = loop.loads.axes
    pc = time.thread_time_ns
    names = ("sensors", "controller", "estimator", "loads", "plant")
    acc: dict[str, list[int]] = {name: [] for name in names}
    clock: list[int] = []
    f_hat = [0.0] * 5
    warm = round(1.0 / plant.dt)
    for k in range(warm + steps):
        t0 = pc()
        y, y_ok, i_m, i_ok = side.sample()
        t1 = pc()
        cmd = ctl.update(y, i_m, f_hat, y_ok, i_ok)
        t2 = pc()
        f_hat = est.update(y, i_m, y_ok, i_ok)
        t3 = pc()
        load = axes(k * plant.dt)
        t4 = pc()
        side.hold(cmd.voltages, load)
        t5 = pc()
        t6 = pc()
        if k >= warm:
            for name, dt in zip(names, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                acc[name].append(dt)
            clock.append(t6 - t5)
    own = float(np.median(clock))
    return {name: max(float(np.median(acc[name])) - own, 0.0) / 1e3 for name in names}


def command_real_time(preset: str, duration: float, runs: int) -> dict[str, object]:
    """`msbs sim --dof 6 --scenario square --json` in a process of its own, `runs` times:
    the best whole-command real-time factor on CPU (user + system of the child) and wall
    time, and the loop's own (the JSON's real_time_factor and real_time_factor_cpu) of that
    run, each as a fraction of the 10x target (TARGET)."""
    argv = [sys.executable, "-m", "msbs_bringup.cli", "sim", "--dof", "6", "--preset", preset]
    argv += ["--scenario", "square", "--duration", f"{duration:g}", "--json"]
    best: dict[str, object] = {}
    for _ in range(runs):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - w0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        out = json.loads(done.stdout)
        row = {
            "command_real_time_cpu": duration / cpu,
            "command_real_time_wall": duration / wall,
            "loop_real_time_wall": out["real_time_factor"],
            "loop_real_time_cpu": out["real_time_factor_cpu"],
            "command_of_target": duration / cpu / TARGET,
            "loop_of_target": out["real_time_factor_cpu"] / TARGET,
            "verdict": "meets" if duration / cpu >= TARGET else "MISSES",
            "swing_mm": out["swing_mm"],
            "load": os.getloadavg()[0],
        }
        if not best or row["command_real_time_cpu"] > best["command_real_time_cpu"]:  # type: ignore[operator]
            best = row
    return best


def _print_command(duration: float, runs: int, cmd: dict[str, object]) -> None:
    """The whole command's real-time factor beside its loop's, each against the target."""
    print(
        f"  msbs sim --dof 6 --scenario square ({duration:g} s, best of {runs}, CPU): "
        f"the command {cmd['command_real_time_cpu']:.1f} x real time "
        f"({cmd['command_of_target']:.2f} of the {TARGET:g}x target: {cmd['verdict']} it), "
        f"its loop {cmd['loop_real_time_cpu']:.1f} x ({cmd['loop_of_target']:.2f}); "
        f"wall time: command {cmd['command_real_time_wall']:.1f} x, "
        f"loop {cmd['loop_real_time_wall']:.1f} x "
        f"(the command: interpreter, imports, K nodes, loop, check, balance); load "
        f"{cmd['load']:.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--preset", choices=PRESETS, action="append", help="default: both")
    ap.add_argument(
        "--command-runs", type=int, default=3, help="runs of `msbs sim --dof 6` (the best kept)"
    )
    args = ap.parse_args()
    print(f"load average (1 min) before the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    out: dict[str, object] = {"duration_s": args.duration}
    for preset in args.preset or PRESETS:
        rows: dict[str, object] = {}
        print(f"\n{preset}, {args.duration:g} s per run")
        print(
            f"  {'scenario':11s} {'RT wall':>8s} {'RT cpu':>7s} {'loop RT cpu':>11s} "
            f"{'loop us/step':>12s} "
            f"{'x swing mm':>10s} {'y swing um':>10s} {'pitch mrad':>10s} {'cond max':>8s} "
            f"{'rho':>9s}"
        )
        for scenario in {**SIXDOF_SCENARIOS, **SIXDOF_OFFLINE_SCENARIOS}:  # liftoff too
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
                "loop_real_time_factor_cpu": m["real_time_factor_cpu"],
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
                f"{row['real_time_factor_cpu']:7.1f} {m['real_time_factor_cpu']:11.1f} "
                f"{row['loop_wall_us_per_step']:12.1f} "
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
        cmd = command_real_time(preset, args.duration, args.command_runs)
        rows["msbs_sim_dof6"] = cmd
        _print_command(args.duration, args.command_runs, cmd)
        out[preset] = rows
    write("sixdof_loop", out)


if __name__ == "__main__":
    main()
