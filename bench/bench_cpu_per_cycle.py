r"""CPU time per control period of each loop process, as `msbs run` starts the graph.

For each layout (`--compose none`: one process per node, as `ros2 run` starts them;
`--compose all`: the composed loop) and each time mode (lockstep, real time) this runs
`msbs run --scenario square --controller pid` and reads each node's own figure,
`process_cpu_per_cycle_us` in its final /diagnostics: the CPU time of its whole process
(every thread, the middleware's included) from its first loop cycle to its last, divided
by the cycles (msbs_plant.timing.LoopStats), so start-up and shutdown do not count. Next
to it, the older figure of bench_graph.py: the process's CPU over its whole life (from
/proc) per plant period, start-up included.

Variants run interleaved with the baseline in the same invocation, so a change in the
machine's load hits both alike: `--variant NAME:VAR=VALUE,VAR=VALUE` sets environment
variables for the variant's runs (e.g. a Fast DDS XML profile), `--variant
NAME:--set=thread_priority=80` passes `msbs run` options.

    scripts/in-env python bench/bench_cpu_per_cycle.py                       # ~1 min
    scripts/in-env python bench/bench_cpu_per_cycle.py --repeat 3 \
        --variant shm:FASTRTPS_DEFAULT_PROFILES_FILE=bench/fastdds/shm_only.xml
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
from pathlib import Path

from common import msbs, run_sampled, write

NODES = ("plant", "ccd_sensor", "disturbance_estimator", "controller")
LAYOUTS = ("none", "all")
MODES = ("lockstep", "real time")


def parse_variant(text: str) -> tuple[str, dict[str, str], list[str]]:
    """NAME:VAR=VALUE,--set=k=v,... -> (name, environment, extra msbs run options)."""
    name, _, rest = text.partition(":")
    env: dict[str, str] = {}
    opts: list[str] = []
    for item in filter(None, rest.split(",")):
        if item.startswith("--"):
            opt, _, value = item.partition("=")
            opts += [opt, value] if value else [opt]
        else:
            var, eq, value = item.partition("=")
            if not eq:
                raise SystemExit(f"--variant {text}: {item!r} is neither VAR=VALUE nor --opt")
            env[var] = value
    return name, env, opts


def one_run(
    layout: str, mode: str, duration: float, env: dict[str, str], opts: list[str]
) -> dict[str, object]:
    argv = msbs(
        "run",
        "--json",
        "--quiet",
        "--compose",
        layout,
        "--scenario",
        "square",
        "--controller",
        "pid",
        "--duration",
        str(duration),
        *opts,
        *(["--lockstep"] if mode == "lockstep" else []),
    )
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # run_sampled's isolated_env() copies os.environ
    try:
        proc, per = run_sampled(argv, timeout=90 + 10 * duration)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    if proc.returncode != 0:
        raise SystemExit(f"msbs run failed ({' '.join(argv)}):\n{proc.stderr[-3000:]}")
    s = json.loads(proc.stdout)
    nodes = {name.rsplit("/", 1)[-1]: kv for name, kv in s["nodes"].items()}
    steps = int(s["steps"])
    rate = float(nodes["plant"]["mean_rate_hz"])
    cpu = {n: float(nodes[n].get("process_cpu_per_cycle_us", "nan")) for n in NODES}
    # Whole-life figure (start-up included): CPU seconds of each process per plant step.
    life = {exe: 1e6 * p["cpu_s"] / steps for exe, p in per.items()}
    if layout == "all":
        # One process: every node reports that process's CPU over its own cycles.
        per_process = {"loop": cpu["plant"]}
    else:
        per_process = cpu
    return {
        "layout": layout,
        "mode": mode,
        "duration_s": duration,
        "steps": steps,
        "plant_rate_hz": rate,
        "steps_per_wall_s": s.get("steps_per_s"),
        "commands_in_time_pct": s.get("commands_in_time_pct"),
        "cpu_us_per_cycle": per_process,
        "cpu_us_per_cycle_total": sum(per_process.values()),
        "lifetime_cpu_us_per_step": life,
    }


def _fmt(v: float) -> str:
    return f"{v:6.1f}" if math.isfinite(v) else "   nan"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=8.0, help="real-time run length [s]")
    ap.add_argument(
        "--lockstep-duration", type=float, default=4.0, help="lockstep run length [simulated s]"
    )
    ap.add_argument(
        "--layout", choices=LAYOUTS, action="append", help="only these layouts (default both)"
    )
    ap.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        action="append",
        help="only these modes (default both)",
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs of each configuration")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        help="NAME:VAR=VALUE,--opt=value,... run interleaved with the baseline",
    )
    ap.add_argument("--no-baseline", action="store_true", help="only the variants")
    ap.add_argument("--name", default="cpu_per_cycle", help="bench/results/<name>.json")
    args = ap.parse_args()
    layouts = args.layout or list(LAYOUTS)
    modes = [m.replace("realtime", "real time") for m in (args.mode or ["lockstep", "realtime"])]
    variants = ([] if args.no_baseline else [("baseline", {}, [])]) + [
        parse_variant(v) for v in args.variant
    ]
    rows: list[dict[str, object]] = []
    print(
        f"{'variant':<14} {'layout':<5} {'mode':<9} {'plant':>6} {'ccd':>6} {'estim':>6} "
        f"{'ctrl':>6} {'total':>7}  us CPU/period  (rate Hz, in time %)"
    )
    for rep in range(args.repeat):
        for layout in layouts:
            for mode in modes:
                for name, env, opts in variants:
                    d = args.lockstep_duration if mode == "lockstep" else args.duration
                    r = one_run(layout, mode, d, env, opts)
                    r.update(variant=name, repeat=rep, env=env, options=opts)
                    rows.append(r)
                    c = r["cpu_us_per_cycle"]
                    assert isinstance(c, dict)
                    cells = [_fmt(c[n]) for n in NODES] if layout == "none" else ["      "] * 4
                    extra = (
                        f"{r['steps_per_wall_s']:.0f} steps/s"
                        if mode == "lockstep"
                        else f"{r['plant_rate_hz']:.0f} Hz, "
                        f"{r['commands_in_time_pct'] or math.nan:.1f} %"
                    )
                    print(
                        f"{name:<14} {layout:<5} {mode:<9} {' '.join(cells)} "
                        f"{_fmt(float(r['cpu_us_per_cycle_total'])):>7}  ({extra})",
                        flush=True,
                    )
    # Medians over the repeats, per variant/layout/mode.
    summary: dict[str, dict[str, float]] = {}
    for r in rows:
        key = f"{r['variant']} | {r['layout']} | {r['mode']}"
        summary.setdefault(key, {"runs": 0})
        summary[key]["runs"] += 1
    for key in summary:
        sel = [r for r in rows if f"{r['variant']} | {r['layout']} | {r['mode']}" == key]
        summary[key]["total_median_us"] = statistics.median(
            float(r["cpu_us_per_cycle_total"]) for r in sel
        )  # type: ignore[arg-type]
    print("\nmedian total CPU per period (us):")
    for key, v in summary.items():
        print(f"  {key:<40} {v['total_median_us']:7.1f}  ({v['runs']} runs)")
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(f"load average {' '.join(load)}")
    write(args.name, {"rows": rows, "summary": summary, "load_average": load})


if __name__ == "__main__":
    main()
