"""The 6-DOF graph in real time (`msbs run --dof 6`, one process per node, 1 kHz: 2 kHz needs
about 2.7 of this machine's 2 CPUs, docs/model-6dof.md Section 17): whether a fault-free run
holds the rod, and its rate, late share and loop latency, over --runs runs.

A measurement, not a test: on a 2-vCPU machine the four SCHED_FIFO processes meet the
kernel's real-time budget (95 % of each CPU; docs/running.md, "The kernel's real-time
budget"), whose 50 ms stops of every FIFO task let the rod reach a lateral stop in some runs
(a full suite, 2026-12-24: three of three attempts), so whether it holds is a figure of the
machine as much as of the code. Prints one line per run and the share held; writes
bench/results/bench_sixdof_realtime.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import tempfile

from common import machine, write


def one_run(duration: float) -> dict[str, object]:
    """One fault-free real-time 6-DOF run: exit code, held, rate, late share, latency."""
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run through scripts/in-env)"
    argv = [exe, "run", "--dof", "6", "--json", "--duration", str(duration), "--late-limit",
            "100", "--set", "control_period=0.001", "--set", "command_hold=0.1",
            "--scenario", "square"]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run(argv, cwd=tmp, capture_output=True, text=True, timeout=600)
    out = json.loads(done.stdout) if done.stdout.strip() else {}
    graph = out.get("graph", {})
    return {
        "exit": done.returncode,
        "held": out.get("held_in_gap"),
        "steps_per_s": graph.get("steps_per_s"),
        "late_pct": graph.get("late_share_pct"),
        "loop_latency_us": graph.get("loop_latency_us"),
        "watchdog_trips": graph.get("plant_guard", {}).get("watchdog_trips"),
        "lost": out.get("lost"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args()
    runs = []
    for i in range(args.runs):
        r = one_run(args.duration)
        runs.append(r)
        print(f"run {i + 1}: " + ", ".join(f"{k} {v}" for k, v in r.items()), flush=True)
    held = sum(1 for r in runs if r["exit"] == 0)
    print(f"6-DOF real time at 1 kHz: {held} of {len(runs)} runs held and passed their verdict")
    write("bench_sixdof_realtime", {"machine": machine(), "runs": runs, "held": held})


if __name__ == "__main__":
    main()
