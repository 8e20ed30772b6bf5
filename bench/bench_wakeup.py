"""The machine's own floor for a 2 kHz loop, as cyclictest measures it: one thread that
sleeps to absolute 500 us deadlines and records how late it wakes, with normal scheduling,
under SCHED_FIFO, and under SCHED_FIFO with /dev/cpu_dma_latency held at 0 (idle CPUs
poll), set with the loop nodes' own helpers (msbs.runtime.realtime), as far as this process
may; no ROS, no Python work in the loop.

Every figure of the ROS graph sits on top of this: a loop whose work plus wake-up must fit
one period cannot be on time more often than the wake-up alone is. Prints p50/p99/p99.5/
p99.9/max and the share of wakes later than 150, 250 and 500 us, and writes
bench/results/bench_wakeup.json.

Each policy runs in a process of its own (`segment`), as a loop node does: the scheduling
and the PM QoS request end with it. bench_graph.py runs the same segments between its
real-time runs, so that each row of the graph has the floor of the same minutes beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from typing import TypeVar

PERIOD_NS = 500_000
# A wake later than this leaves the loop less than half its period for its work: the floor's
# "late" share, the denominator of bench_graph's ratio (the graph's own late share counts
# commands that missed their period).
LATE_US = 250
THRESHOLDS_US = (150, LATE_US, 500)
R = TypeVar("R")
# The scheduling of a floor segment: (thread_priority, cpu_dma_latency), as the graph's
# parameters name them (0 / -1: not asked for).
POLICIES = {"other": (0, -1), "fifo": (80, -1), "fifo + cpu_dma_latency 0": (80, 0)}


def wake_latencies(n: int) -> list[int]:
    lat = []
    nxt = time.monotonic_ns() + PERIOD_NS
    for _ in range(n):
        left = nxt - time.monotonic_ns()
        if left > 0:
            time.sleep(left / 1e9)
        lat.append(time.monotonic_ns() - nxt)
        nxt += PERIOD_NS
    return sorted(lat)


def summary(lat: list[int]) -> dict[str, float]:
    """Percentiles (exact, us) and late shares (%) of wake latencies in ns."""
    lat = sorted(lat)
    n = len(lat)

    def q(p: float) -> float:
        return lat[min(int(n * p), n - 1)] / 1e3

    out = {
        "p50_us": q(0.5),
        "p99_us": q(0.99),
        "p99_5_us": q(0.995),
        "p99_9_us": q(0.999),
        "max_us": lat[-1] / 1e3,
    }
    for us in THRESHOLDS_US:
        out[f"late_{us}us_pct"] = 100.0 * sum(x > us * 1000 for x in lat) / n
    out["wakes"] = n
    return out


def _apply(priority: int, latency: int) -> tuple[str, str, list[str]]:
    """Scheduling of this process as configure_process gives a loop node: (policy text,
    cpu_dma_latency held, refusals)."""
    from msbs.runtime import realtime

    refused = []
    held = "system"
    if latency >= 0:
        why = realtime.hold_cpu_latency(latency)
        if why:
            refused.append(why)
        else:
            held = f"{latency} us"
    if priority:
        why = realtime.set_fifo_priority(priority)
        if why:
            refused.append(why)
    policy, prio = realtime.scheduling()
    return (f"{policy} {prio}" if prio else policy), held, refused


def segment(priority: int, latency: int, seconds: float) -> dict[str, object]:
    """One floor measurement in a fresh process: {"scheduling", "cpu_dma_latency",
    "refused", "latencies_ns", "load_1min", "busy_pct"} (busy_pct: the share of all CPUs
    busy meanwhile, which is the rest of the machine: the loop itself sleeps)."""
    from common import cpu_busy

    busy = cpu_busy()
    proc = subprocess.run(
        [
            sys.executable,
            __file__,
            "--segment",
            str(priority),
            str(latency),
            "--seconds",
            str(seconds),
        ],
        capture_output=True,
        text=True,
        timeout=60 + 2 * seconds,
    )
    if proc.returncode != 0:
        raise SystemExit(f"floor segment failed: {proc.stderr[-2000:]}")
    out = json.loads(proc.stdout)
    out.update(load_1min=os.getloadavg()[0], busy_pct=busy())
    return out


def floor_of(segments: list[dict[str, object]]) -> dict[str, object]:
    """The pooled floor of the segments around a row, with each segment's own late share."""
    lat: list[int] = []
    for seg in segments:
        lat += seg["latencies_ns"]  # type: ignore[arg-type]
    out: dict[str, object] = dict(summary(lat))
    out.update(
        scheduling=segments[0]["scheduling"],
        cpu_dma_latency=segments[0]["cpu_dma_latency"],
        refused=sorted({w for seg in segments for w in seg["refused"]}),  # type: ignore[attr-defined]
        segments=[
            {
                "late_pct": summary(seg["latencies_ns"])[f"late_{LATE_US}us_pct"],  # type: ignore[arg-type]
                "load_1min": seg["load_1min"],
                "busy_pct": seg["busy_pct"],
            }
            for seg in segments
        ],
    )
    return out


def interleaved(
    policy: tuple[int, int],
    jobs: list[tuple[str, Callable[[], R]]],
    seconds: float,
    rounds: int = 1,
) -> tuple[dict[str, tuple[list[R], dict[str, object]]], dict[str, object]]:
    """Run each job `rounds` times between floor segments of `policy` ((thread_priority,
    cpu_dma_latency), the jobs' own scheduling): floor, job 1, floor, job 2, ..., floor.
    Per job label: its results and the floor pooled from the segments next to its runs;
    and the floor pooled from every segment of the run (more wakes: see ratio_to_floor)."""
    floors = [segment(*policy, seconds)]
    out: dict[str, list[R]] = {label: [] for label, _job in jobs}
    around: dict[str, set[int]] = {label: set() for label, _job in jobs}
    for _ in range(rounds):
        for label, job in jobs:
            around[label] |= {len(floors) - 1, len(floors)}
            out[label].append(job())
            floors.append(segment(*policy, seconds))
    per_job = {
        label: (out[label], floor_of([floors[i] for i in sorted(around[label])]))
        for label, _job in jobs
    }
    return per_job, floor_of(floors)


def late_wakes(floor: dict[str, object]) -> int:
    """How many of the floor's wakes were more than LATE_US late."""
    return round(float(floor[f"late_{LATE_US}us_pct"]) * int(floor["wakes"]) / 100.0)  # type: ignore[arg-type, call-overload]


def ratio_to_floor(late_pct: float, floor: dict[str, object]) -> dict[str, object]:
    """A share of late events (%) over the floor's share of wakes > LATE_US late ("ratio"),
    and over its wakes outside the period (> 500 us); with no late wake in the floor, only
    a lower bound ("ratio_at_least", one wake's share as the floor's).

    A quiet machine's real-time floor has a handful of late wakes in 10,000, so the ratio
    carries the floor's counting error: "ratio_interval_95" is the ratio over the exact
    95 % Poisson interval of the floor's count (upper end None when it counted none)."""
    from scipy.stats import chi2

    floor_pct = float(floor[f"late_{LATE_US}us_pct"])  # type: ignore[arg-type]
    floor_500 = float(floor["late_500us_pct"])  # type: ignore[arg-type]
    wakes = int(floor["wakes"])  # type: ignore[call-overload]
    k = late_wakes(floor)
    lo = chi2.ppf(0.025, 2 * k) / 2 if k else 0.0
    hi = chi2.ppf(0.975, 2 * k + 2) / 2
    return {
        "ratio": late_pct / floor_pct if floor_pct > 0 else None,
        "ratio_at_least": late_pct / (100.0 / wakes) if floor_pct == 0 else None,
        "ratio_interval_95": [
            late_pct / (100.0 * hi / wakes),
            late_pct / (100.0 * lo / wakes) if lo > 0 else None,
        ],
        "floor_late_wakes": k,
        "ratio_vs_floor_500us": late_pct / floor_500 if floor_500 > 0 else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0, help="per scheduling policy")
    ap.add_argument(
        "--segment",
        nargs=2,
        type=int,
        metavar=("PRIORITY", "LATENCY"),
        help="(internal) measure one segment in this process and print JSON",
    )
    args = ap.parse_args()
    n = round(args.seconds * 1e9 / PERIOD_NS)
    if args.segment:
        policy, held, refused = _apply(*args.segment)
        print(
            json.dumps(
                {
                    "scheduling": policy,
                    "cpu_dma_latency": held,
                    "refused": refused,
                    "latencies_ns": wake_latencies(n),
                }
            )
        )
        return
    from common import write

    results: dict[str, object] = {}
    print(f"wake-up latency at 2 kHz, {n} wakes per policy (no ROS)")
    for name, (priority, latency) in POLICIES.items():
        seg = segment(priority, latency, args.seconds)
        r: dict[str, object] = {
            **summary(seg["latencies_ns"]),  # type: ignore[arg-type]
            "scheduling": seg["scheduling"],
            "cpu_dma_latency": seg["cpu_dma_latency"],
            "refused": seg["refused"],
            "load_1min": seg["load_1min"],
            "busy_pct": seg["busy_pct"],
        }
        results[name] = r
        for why in seg["refused"]:  # type: ignore[attr-defined]
            print(f"  {name}: {why}")
        print(
            f"  {name:>24} ({r['scheduling']}, cpu latency {r['cpu_dma_latency']}): late by "
            f"p50 {r['p50_us']:.0f} / p99 {r['p99_us']:.0f} / p99.5 {r['p99_5_us']:.0f} / "
            f"p99.9 {r['p99_9_us']:.0f} / max {r['max_us']:.0f} us; "
            + ", ".join(f"{r[f'late_{us}us_pct']:.2f} % > {us} us" for us in THRESHOLDS_US)
            + f"; machine {r['busy_pct']:.0f} % busy, load {r['load_1min']:.2f}"
        )
    write("bench_wakeup", results)


if __name__ == "__main__":
    main()
