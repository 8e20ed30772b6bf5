"""The 2 kHz graph as `msbs run` starts it, in each process layout, EventsExecutor against
the SingleThreadedExecutor baseline, in one run of this script.

Real time: fraction of control periods whose command reached the plant in time, sample
-> command latency (controller: stamp of CCD sample k, the instant x(k) held, to its
command) and the loop latency (plant: publish of state k to the reception of the command
answering k), plant period jitter, CPU and peak RSS per process. All timing comes from
the nodes' own histograms (their final /diagnostics), so no extra subscriber loads the
loop. Lockstep: simulated seconds per wall second. Targets (issue 7): >= 99.5 % commands
in time, p99 sample -> command < 500 us, lockstep >= 1x across processes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from common import msbs, run_sampled, write

RT = (80, 0)  # thread_priority, cpu_dma_latency of the "rt" runs
# (label, --compose, executor, thread_priority, cpu_dma_latency, bag, long run), in this
# order; "rt" = SCHED_FIFO 80 and cpu_dma_latency 0 (docs/graph.md, Real-time scheduling).
REAL_TIME = (
    ("processes", "none", "events", 0, -1, False, True),
    ("processes", "none", "single", 0, -1, False, True),
    ("processes rt", "none", "events", *RT, False, False),
    ("pairs rt", "pairs", "events", *RT, False, False),
    ("all rt", "all", "events", *RT, False, False),
    ("all rt + bag", "all", "events", *RT, True, False),
)
# (--compose, executor, rt settings): lockstep.
LOCKSTEP = (("none", "events", False), ("none", "single", False), ("none", "events", True),
            ("pairs", "events", False), ("pairs", "events", True), ("all", "events", False))


def scheduling_args(priority: int, latency: int) -> list[str]:
    return ["--set", f"thread_priority={priority}", "--set", f"cpu_dma_latency={latency}"]


def _mm(v: object) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)  # None: run too short for metrics


def _f(kv: dict[str, str], key: str) -> float:
    try:
        return float(kv[key])
    except (KeyError, ValueError):
        return float("nan")


def real_time(compose: str, executor: str, priority: int, latency: int, bag: bool,
              duration: float, controller: str) -> dict[str, object]:
    tmp = Path(tempfile.mkdtemp(prefix="msbs-bench-"))
    try:
        extra = ["--bag", str(tmp / "bag")] if bag else []
        proc, per = run_sampled(msbs("run", "--json", "--quiet", "--executor", executor,
                                     "--compose", compose, "--scenario", "square",
                                     "--controller", controller, "--duration", str(duration),
                                     *scheduling_args(priority, latency), *extra),
                                timeout=60 + 4 * duration)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if proc.returncode != 0:
        raise SystemExit(f"msbs run failed: {proc.stderr[-2000:]}")
    s = json.loads(proc.stdout)
    plant, ctl = s["nodes"]["plant"], s["nodes"]["controller"]
    steps = int(plant["sent:/msbs/plant/state"])
    late = int(plant["late_commands"])
    rate = _f(plant, "mean_rate_hz")
    for p in per.values():
        p["cpu_us_per_cycle"] = 1e4 * p["cpu_pct"] / rate
    return {
        "compose": compose, "executor": executor, "thread_priority": priority,
        "scheduling": plant.get("scheduling"), "cpu_dma_latency": plant.get("cpu_dma_latency"),
        "bag": bag, "duration_s": duration,
        "steps": steps, "plant_rate_hz": rate, "deadline_misses": int(plant["deadline_misses"]),
        "commands_in_time_pct": 100.0 * (steps - late) / steps,
        "sample_to_command_us_p50": _f(ctl, "sample_to_command_p50_us"),
        "sample_to_command_us_p99": _f(ctl, "sample_to_command_p99_us"),
        "sample_to_command_us_max": _f(ctl, "sample_to_command_max_us"),
        "loop_us_p50": _f(plant, "loop_p50_us"), "loop_us_p99": _f(plant, "loop_p99_us"),
        "loop_us_max": _f(plant, "loop_max_us"),
        "tick_jitter_us_p99": _f(plant, "jitter_p99_us"),
        # Includes the watchdog's safe output after the plant stops, until the nodes do.
        "safe_output_cycles": int(ctl["safe_cycles"]), "swing_mm": s["swing_mm"],
        "processes": per}


def lockstep(compose: str, executor: str, rt: bool, duration: float) -> dict[str, object]:
    proc, per = run_sampled(msbs("run", "--json", "--quiet", "--lockstep", "--executor",
                                 executor, "--compose", compose, "--scenario", "square",
                                 "--controller", "dfcf", "--duration", str(duration),
                                 *(scheduling_args(*RT) if rt else ())),
                            timeout=600)
    if proc.returncode != 0:
        raise SystemExit(f"msbs run failed: {proc.stderr[-2000:]}")
    s = json.loads(proc.stdout)
    return {"compose": compose, "executor": executor, "rt": rt, "duration_s": duration,
            "wall_s": s["wall_s"], "real_time_factor": duration / s["wall_s"],
            "steps_per_s": s["steps_per_s"], "swing_mm": s["swing_mm"], "processes": per}


def show_rt(label: str, r: dict[str, object]) -> None:
    print(f"  real time [{label:>12}, {r['executor']:>6}, {r['scheduling']}, cpu latency "
          f"{r['cpu_dma_latency']}] plant "
          f"{r['plant_rate_hz']:.0f} Hz, commands in time {r['commands_in_time_pct']:.2f} % "
          f"(target 99.5), sample->command p50/p99/max {r['sample_to_command_us_p50']:.0f}/"
          f"{r['sample_to_command_us_p99']:.0f}/{r['sample_to_command_us_max']:.0f} us "
          f"(target p99 < 500), loop p50/p99 {r['loop_us_p50']:.0f}/{r['loop_us_p99']:.0f} us,"
          f" jitter p99 {r['tick_jitter_us_p99']:.0f} us, swing {_mm(r['swing_mm'])} mm")
    for exe, p in sorted(r["processes"].items()):  # type: ignore[union-attr]
        print(f"      {exe:<66} CPU {p['cpu_pct']:5.1f} % ({p['cpu_us_per_cycle']:4.0f} us/cycle)"
              f"  peak RSS {p['rss_peak_mb']:5.1f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0,
                    help="real-time seconds of the main runs (separate processes, both "
                         "executors: issue 7's 60 s)")
    ap.add_argument("--short", type=float, default=12.0,
                    help="real-time seconds of the other runs (fifo, composed, bag), so "
                         "make bench stays under 5 minutes")
    ap.add_argument("--only", help="run only the real-time runs whose label contains this "
                                   "(e.g. 'all fifo'), at --duration, and no lockstep")
    ap.add_argument("--lockstep-duration", type=float, default=2.0)
    ap.add_argument("--controller", default="pid")
    args = ap.parse_args()
    results: dict[str, object] = {"real_time": {}, "lockstep": {}}
    print(f"graph as msbs run starts it, square load, controller {args.controller}")
    for label, compose, ex, prio, latency, bag, long in REAL_TIME:
        if args.only and args.only not in label:
            continue
        r = real_time(compose, ex, prio, latency, bag,
                      args.duration if long or args.only else args.short, args.controller)
        results["real_time"][f"{label} [{ex}]"] = r  # type: ignore[index]
        show_rt(label, r)
    if args.only:
        write("bench_graph_" + args.only.replace(" ", "_").replace("+", "and"), results)
        return
    for compose, ex, rt in LOCKSTEP:
        r = lockstep(compose, ex, rt, args.lockstep_duration)
        results["lockstep"][f"{compose}{' rt' if rt else ''} [{ex}]"] = r  # type: ignore[index]
        print(f"  lockstep  [compose {compose:>5}{' rt' if rt else '   '}, {ex:>6}] "
              f"{r['real_time_factor']:.2f}x real "
              f"time ({r['steps_per_s']:.0f} steps/s; target >= 1x), swing "
              f"{_mm(r['swing_mm'])} mm")
    rt, ls = results["real_time"], results["lockstep"]
    ev, si = rt["processes [events]"], rt["processes [single]"]  # type: ignore[index]
    ratios = {
        "rt_sample_to_command_p99": si["sample_to_command_us_p99"]
        / ev["sample_to_command_us_p99"],
        "rt_commands_in_time": ev["commands_in_time_pct"] / si["commands_in_time_pct"],
        "lockstep_speed": ls["none [events]"]["real_time_factor"]  # type: ignore[index]
        / ls["none [single]"]["real_time_factor"],  # type: ignore[index]
    }
    results["events_vs_single"] = ratios
    print("  EventsExecutor vs SingleThreaded (separate processes): p99 sample->command "
          f"{ratios['rt_sample_to_command_p99']:.2f}x lower, commands in time "
          f"{ratios['rt_commands_in_time']:.2f}x, lockstep {ratios['lockstep_speed']:.2f}x "
          "faster")
    write("bench_graph", results)


if __name__ == "__main__":
    main()
