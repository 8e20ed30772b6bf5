"""The 2 kHz graph as separate processes (as `msbs run`), EventsExecutor against the
SingleThreadedExecutor baseline, in one run of this script.

Real time (default 60 s each): fraction of control periods whose command reached the
plant in time, sample-to-command latency (CCD sample -> command, both as received by the
recorder, and plant tick -> command), plant timer jitter, CPU and peak RSS per node.
Lockstep: simulated seconds per wall second. Targets: >= 99.5 % commands in time, p99
latency < 500 us, lockstep >= 1x across processes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
from common import msbs, run_sampled, write

from msbs_bringup import bag

DT = 0.0005


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def latencies(path: Path) -> dict[str, float]:
    s = bag.read_series(path, topics=["/msbs/plant/state", "/msbs/ccd/position",
                                      "/msbs/controller/command"])
    st, pos, cmd = s["/msbs/plant/state"], s["/msbs/ccd/position"], s["/msbs/controller/command"]
    pos_rx = dict(zip(pos["sample_index"].tolist(), pos["log_time_ns"].tolist(), strict=True))
    tick = dict(zip(st["step"].tolist(), st["stamp_ns"].tolist(), strict=True))
    sample_to_cmd, tick_to_cmd = [], []
    answered: set[int] = set()
    repeats = 0
    for k, rx in zip(cmd["sample_index"].tolist(), cmd["log_time_ns"].tolist(), strict=True):
        # Only the first command naming sample k answers it: the controller's stale-input
        # watchdog repeats the last index every stale_timeout periods (all the more once
        # the plant has stopped), and those repeats would count as ever longer latencies.
        if k in answered:
            repeats += 1
            continue
        answered.add(k)
        if k in pos_rx:
            sample_to_cmd.append(rx - pos_rx[k])
        if k in tick:
            tick_to_cmd.append(rx - tick[k])
    a = np.array(sample_to_cmd) / 1e3
    b = np.array(tick_to_cmd) / 1e3
    ticks = np.sort(st["stamp_ns"]) / 1e3
    jitter = np.abs(np.diff(ticks) - DT * 1e6)
    return {"sample_to_command_us_p50": pct(a, 50), "sample_to_command_us_p99": pct(a, 99),
            "sample_to_command_us_max": float(a.max()) if a.size else float("nan"),
            "tick_to_command_us_p50": pct(b, 50), "tick_to_command_us_p99": pct(b, 99),
            "tick_jitter_us_p99": pct(jitter, 99), "commands_recorded": int(a.size),
            "repeated_commands": repeats,
            "safe_output_commands": int(np.count_nonzero(cmd["safe_output"]))}


def real_time(executor: str, duration: float, controller: str) -> dict[str, object]:
    tmp = Path(tempfile.mkdtemp(prefix="msbs-bench-"))
    try:
        path = tmp / "bag"
        proc, per = run_sampled(msbs("run", "--json", "--quiet", "--executor", executor,
                                     "--scenario", "square", "--controller", controller,
                                     "--duration", str(duration), "--bag", str(path)),
                                timeout=60 + 4 * duration)
        if proc.returncode != 0:
            raise SystemExit(f"msbs run failed: {proc.stderr[-2000:]}")
        s = json.loads(proc.stdout)
        plant = s["nodes"]["plant"]
        steps = int(plant["sent:/msbs/plant/state"])
        late = int(plant["late_commands"])
        out: dict[str, object] = {
            "executor": executor, "duration_s": duration, "steps": steps,
            "plant_rate_hz": float(plant["mean_rate_hz"]),
            "deadline_misses": int(plant["deadline_misses"]),
            "commands_in_time_pct": 100.0 * (steps - late) / steps,
            "ccd_rate_at_controller_hz": s["position_rate_hz"], "swing_mm": s["swing_mm"],
            **latencies(path), "processes": per}
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def lockstep(executor: str, duration: float) -> dict[str, object]:
    proc, per = run_sampled(msbs("run", "--json", "--quiet", "--lockstep", "--executor",
                                 executor, "--scenario", "square", "--controller", "dfcf",
                                 "--duration", str(duration)), timeout=600)
    if proc.returncode != 0:
        raise SystemExit(f"msbs run failed: {proc.stderr[-2000:]}")
    s = json.loads(proc.stdout)
    return {"executor": executor, "duration_s": duration, "wall_s": s["wall_s"],
            "real_time_factor": duration / s["wall_s"], "steps_per_s": s["steps_per_s"],
            "swing_mm": s["swing_mm"], "processes": per}


def show_rt(r: dict[str, object]) -> None:
    print(f"  real time [{r['executor']:>6}] plant {r['plant_rate_hz']:.0f} Hz, commands in "
          f"time {r['commands_in_time_pct']:.1f} % (target 99.5), sample->command p50/p99/max "
          f"{r['sample_to_command_us_p50']:.0f}/{r['sample_to_command_us_p99']:.0f}/"
          f"{r['sample_to_command_us_max']:.0f} us (target p99 < 500), tick->command p50/p99 "
          f"{r['tick_to_command_us_p50']:.0f}/{r['tick_to_command_us_p99']:.0f} us, tick "
          f"jitter p99 {r['tick_jitter_us_p99']:.0f} us, swing {r['swing_mm']:.2f} mm, "
          f"{r['safe_output_commands']} safe-output commands")
    for exe, p in sorted(r["processes"].items()):  # type: ignore[union-attr]
        print(f"      {exe:<22} CPU {p['cpu_pct']:5.1f} %  peak RSS {p['rss_peak_mb']:6.1f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0, help="real-time seconds per run")
    ap.add_argument("--lockstep-duration", type=float, default=4.0)
    ap.add_argument("--controller", default="pid")
    args = ap.parse_args()
    results: dict[str, object] = {"real_time": {}, "lockstep": {}}
    print(f"graph as separate processes, square load, controller {args.controller}")
    for ex in ("events", "single"):
        r = real_time(ex, args.duration, args.controller)
        results["real_time"][ex] = r  # type: ignore[index]
        show_rt(r)
    for ex in ("events", "single"):
        r = lockstep(ex, args.lockstep_duration)
        results["lockstep"][ex] = r  # type: ignore[index]
        print(f"  lockstep  [{ex:>6}] {r['real_time_factor']:.2f}x real time "
              f"({r['steps_per_s']:.0f} steps/s; target >= 1x), swing {r['swing_mm']:.3f} mm")
    rt, ls = results["real_time"], results["lockstep"]
    ratios = {
        "rt_sample_to_command_p99": rt["single"]["sample_to_command_us_p99"]  # type: ignore[index]
        / rt["events"]["sample_to_command_us_p99"],  # type: ignore[index]
        "lockstep_speed": ls["events"]["real_time_factor"]  # type: ignore[index]
        / ls["single"]["real_time_factor"],  # type: ignore[index]
    }
    results["events_vs_single"] = ratios
    print("  EventsExecutor vs SingleThreaded: p99 latency "
          f"{ratios['rt_sample_to_command_p99']:.2f}x lower, lockstep "
          f"{ratios['lockstep_speed']:.2f}x faster")
    write("bench_graph", results)


if __name__ == "__main__":
    main()
