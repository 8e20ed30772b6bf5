"""The 6-DOF graph in real time as `msbs run --dof 6` starts it (composed in one process,
`--compose all`, at 2 kHz; docs/model-6dof.md Section 17), against the machine's floor
measured in the same minutes: whether a fault-free run holds the rod, its plant rate,
late share, loop latency and CPU, over --runs runs.

Every run goes between floor segments (bench_wakeup.interleaved: an empty 2 kHz loop, no
ROS, in a process of its own at the runs' scheduling, SCHED_FIFO 80 and cpu_dma_latency 0),
floor, run, floor, run, ..., floor, so each run has the floor of the minutes around it. The
figure that carries from one day to the next is the **ratio** (bench_graph.py's): the
run's share of late commands (a command that had not reached the plant at the next tick)
over the floor's share of late wakes (more than bench_wakeup.LATE_US = 250 us after the
deadline). Target, as bench_graph's composed rows: no more than 2x the machine's floor,
and the plant's rate at 1/T_s (a tick later than 1.5 periods skips the periods it overran,
so a rate below 2000 Hz is work that did not fit the period).

A measurement, not a test: on a 2-vCPU machine shared with other engineers' runs the
kernel's real-time budget (95 % of each CPU; docs/running.md, "The kernel's real-time
budget") and the host's stalls move these figures from minute to minute. `--compose` and
`--period` run the other layouts and rates (one process per node held 1 kHz only, about
2.7 of this machine's 2 CPUs at 2 kHz). Prints one line per run and the summary; writes
bench/results/bench_sixdof_realtime.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import tempfile

from bench_wakeup import LATE_US, POLICIES, interleaved, ratio_to_floor
from common import machine, write

RT = POLICIES["fifo + cpu_dma_latency 0"]  # the scheduling msbs run chooses here
TARGET_RATIO = 2.0  # bench_graph.py's composed target: <= 2x the floor's late share


def one_run(duration: float, compose: str, period: float) -> dict[str, object]:
    """One fault-free real-time 6-DOF run: exit code, held, rate, late share, latency, CPU."""
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run through scripts/in-env)"
    argv = [exe, "run", "--dof", "6", "--json", "--duration", str(duration), "--late-limit",
            "100", "--compose", compose, "--set", f"control_period={period:g}",
            "--set", "command_hold=0.1", "--scenario", "square"]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run(argv, cwd=tmp, capture_output=True, text=True, timeout=600)
    out = json.loads(done.stdout) if done.stdout.strip() else {}
    graph = out.get("graph", {})
    return {
        "exit": done.returncode,
        "held": out.get("held_in_gap"),
        "compose": graph.get("compose"),
        "plant_rate_hz": graph.get("plant_rate_hz"),
        "late_pct": graph.get("late_share_pct"),
        "deadline_misses": graph.get("deadline_misses"),
        "loop_latency_us": graph.get("loop_latency_us"),
        "cpu_percent": graph.get("cpu_percent"),
        "process_cpu_per_step_us": graph.get("process_cpu_per_step_us"),
        "watchdog_trips": graph.get("plant_guard", {}).get("watchdog_trips"),
        "lost": out.get("lost"),
        "stderr_tail": done.stderr[-600:] if done.returncode else "",
    }


def _line(i: int, r: dict[str, object], floor: dict[str, object]) -> str:
    lat = r["loop_latency_us"] or {}
    assert isinstance(lat, dict)
    ratio = ratio_to_floor(float(r["late_pct"] or 0.0), floor)  # type: ignore[arg-type]
    return (
        f"run {i}: exit {r['exit']}, held {r['held']}, plant {r['plant_rate_hz']} Hz, late "
        f"{r['late_pct']} %, misses {r['deadline_misses']}, loop latency p50/p99/max "
        f"{lat.get('p50')}/{lat.get('p99')}/{lat.get('max')} us, CPU {r['cpu_percent']}, "
        f"floor late {floor[f'late_{LATE_US}us_pct']:.3f} %, ratio {_fmt(ratio)}"
    )


def _fmt(ratio: dict[str, object]) -> str:
    if ratio["ratio"] is not None:
        return f"{float(ratio['ratio']):.1f}x"  # type: ignore[arg-type]
    return f">= {float(ratio['ratio_at_least']):.1f}x (no late wake in the floor)"  # type: ignore[arg-type]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=6.0, help="seconds per run")
    ap.add_argument("--compose", choices=("all", "pairs", "none"), default="all")
    ap.add_argument("--period", type=float, default=0.0005, help="control_period [s]")
    ap.add_argument("--floor", type=float, default=3.0, help="seconds per floor segment")
    args = ap.parse_args()
    job = ("run", lambda: one_run(args.duration, args.compose, args.period))
    per_job, whole = interleaved(RT, [job], args.floor, args.runs)
    runs, floor = per_job["run"]
    for i, r in enumerate(runs, 1):
        print(_line(i, r, floor), flush=True)
    held = sum(1 for r in runs if r["exit"] == 0)
    late = statistics.mean(float(r["late_pct"] or 0.0) for r in runs)  # type: ignore[arg-type]
    rates = [float(r["plant_rate_hz"] or 0.0) for r in runs]  # type: ignore[arg-type]
    ratio = ratio_to_floor(late, floor)
    hz = 1.0 / args.period
    # The periods the plant's ticker skipped (overrun): against the floor's wakes later
    # than a whole period, which skip one as well.
    skipped = statistics.mean(max(0.0, 100.0 * (1.0 - r / hz)) for r in rates)
    print(
        f"6-DOF real time, --compose {args.compose}, {hz:g} Hz: {held} of {len(runs)} runs "
        f"held and passed their verdict; plant rate {min(rates):.0f}-{max(rates):.0f} Hz "
        f"(target {hz:g}); late {late:.2f} % against the floor's {LATE_US} us late wakes "
        f"{float(floor[f'late_{LATE_US}us_pct']):.3f} % (p99 {floor['p99_us']} us): "  # type: ignore[arg-type]
        f"{_fmt(ratio)} the floor (target: no more than {TARGET_RATIO:g}x the machine's floor); "
        f"periods skipped {skipped:.2f} % against the floor's wakes > 500 us "
        f"{float(floor['late_500us_pct']):.3f} %"  # type: ignore[arg-type]
    )
    write(
        "bench_sixdof_realtime",
        {
            "machine": machine(),
            "compose": args.compose,
            "control_period": args.period,
            "runs": runs,
            "held": held,
            "late_pct_mean": late,
            "periods_skipped_pct_mean": skipped,
            "ratio_to_floor": ratio,
            "floor": {k: v for k, v in floor.items() if k != "segments"},
            "floor_segments": floor.get("segments"),
            "run_floor_wakes": whole.get("wakes"),
        },
    )


if __name__ == "__main__":
    main()
