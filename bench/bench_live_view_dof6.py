r"""The 6-DOF loop's cost of its live view (`msbs run --dof 6 --live`, msbs_bringup.live_dof6),
in real time: the CPU of each process as a share of one CPU (the run's own
`graph.cpu_percent`, from step 0 to the end), the plant's rate and deadline misses, the
loop latency and the late commands, without and with the live view, interleaved
(baseline, live, baseline, live, ...) so a change in a shared machine's load hits both
alike.

With the live view, bench_live_view's Foxglove client is connected for the whole run,
subscribed to every channel (the worst case: the view takes a topic only while someone
watches it); its message count per channel is in the results. In the default layout
(`--compose all`) the view takes the loop topics from the loop trace (msbs_bringup.live_feed),
so the loop process's figure with and without it is the one to compare; judge both beside
a floor of the same minutes (bench/bench_wakeup.py) on a shared machine.

    scripts/in-env python bench/bench_live_view_dof6.py              # 2 x 2 runs of 3 s
    scripts/in-env python bench/bench_live_view_dof6.py --repeat 3 --compose pairs
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Any

from bench_live_view import run_watched, with_client_counts
from common import msbs, write


def one_run(duration: float, compose: str, live: bool) -> dict[str, Any]:
    """One real-time `msbs run --dof 6` (the default case), with or without --live and a
    client on every channel; the figures of its `graph`."""
    argv = msbs("run", "--dof", "6", "--json", "--quiet", "--duration", str(duration))
    argv += ["--compose", compose, "--late-limit", "100"]  # lateness measured, not failed
    proc, _per, client = run_watched(argv, live, duration)
    try:
        graph = json.loads(proc.stdout)["graph"]
    except (ValueError, KeyError):
        raise SystemExit(f"msbs run failed ({' '.join(argv)}):\n{proc.stderr[-3000:]}") from None
    cpu = graph["cpu_percent"]
    loop = [v for k, v in cpu.items() if k not in ("runner", "live_view") and v is not None]
    row: dict[str, Any] = {
        "live": live,
        "exit_code": proc.returncode,
        "compose": graph.get("compose"),
        "steps_per_s": graph.get("steps_per_s"),
        "deadline_misses": graph.get("deadline_misses"),
        "late_commands": graph.get("late_commands"),
        "loop_latency_us": graph.get("loop_latency_us"),
        "cpu_percent": cpu,
        "loop_cpu_percent": sum(loop),
        "live_view_cpu_percent": cpu.get("live_view"),
    }
    return with_client_counts(row, client)


def _median(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [float(r[key]) for r in rows if r.get(key) is not None]
    return statistics.median(vals) if vals else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=3.0, help="real-time run length [s]")
    ap.add_argument("--compose", choices=("all", "pairs", "none"), default="all")
    ap.add_argument("--repeat", type=int, default=2, help="pairs (baseline, live)")
    ap.add_argument("--name", default="live_view_dof6", help="bench/results/<name>.json")
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    print(f"{'live':<5} {'loop CPU %':>10} {'view CPU %':>10} {'rate Hz':>8} {'misses':>7}")
    for rep in range(args.repeat):
        for live in (False, True):
            r = one_run(args.duration, args.compose, live)
            r["repeat"] = rep
            rows.append(r)
            view = r["live_view_cpu_percent"]
            print(
                f"{'yes' if live else 'no':<5} {r['loop_cpu_percent']:10.1f} "
                f"{'-' if view is None else f'{view:.1f}':>10} {r['steps_per_s']!s:>8} "
                f"{r['deadline_misses']!s:>7}",
                flush=True,
            )
    base = [r for r in rows if not r["live"]]
    with_view = [r for r in rows if r["live"]]
    summary = {
        "runs_each": len(base),
        "baseline_loop_cpu_percent_median": _median(base, "loop_cpu_percent"),
        "live_loop_cpu_percent_median": _median(with_view, "loop_cpu_percent"),
        "live_view_cpu_percent_median": _median(with_view, "live_view_cpu_percent"),
        "baseline_steps_per_s_median": _median(base, "steps_per_s"),
        "live_steps_per_s_median": _median(with_view, "steps_per_s"),
    }
    print(json.dumps(summary))
    load = Path("/proc/loadavg").read_text().split()[:3]
    print(f"load average {' '.join(load)}")
    write(args.name, {"rows": rows, "summary": summary, "load_average": load})


if __name__ == "__main__":
    main()
