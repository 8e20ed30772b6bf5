"""The machine's own floor for a 2 kHz loop, as cyclictest measures it: one thread that
sleeps to absolute 500 us deadlines and records how late it wakes, with normal scheduling,
under SCHED_FIFO, and under SCHED_FIFO with /dev/cpu_dma_latency held at 0 (idle CPUs
poll; msbs_core.realtime.hold_cpu_latency), as far as this process may; no ROS, no
Python work in the loop.

Every figure of the ROS graph sits on top of this: a loop whose work plus wake-up must fit
one period cannot be on time more often than the wake-up alone is. Prints p50/p99/p99.5/
p99.9/max and the share of wakes later than 150 us and 250 us, and writes
bench/results/bench_wakeup.json.
"""

from __future__ import annotations

import argparse
import os
import time

PERIOD_NS = 500_000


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
    n = len(lat)

    def q(p: float) -> float:
        return lat[min(int(n * p), n - 1)] / 1e3

    return {"p50_us": q(0.5), "p99_us": q(0.99), "p99_5_us": q(0.995), "p99_9_us": q(0.999),
            "max_us": lat[-1] / 1e3,
            "late_150us_pct": 100.0 * sum(x > 150_000 for x in lat) / n,
            "late_250us_pct": 100.0 * sum(x > 250_000 for x in lat) / n, "wakes": n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0, help="per scheduling policy")
    ap.add_argument("--priority", type=int, default=80)
    args = ap.parse_args()
    from common import write

    n = round(args.seconds * 1e9 / PERIOD_NS)
    results: dict[str, object] = {}
    print(f"wake-up latency at 2 kHz, {n} wakes per policy (no ROS)")
    from msbs_core import realtime

    for policy in ("other", "fifo", "fifo + cpu_dma_latency 0"):
        if policy == "fifo":
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
            except OSError as exc:
                print(f"  fifo: not permitted here ({exc.strerror})")
                results["fifo"] = {"refused": exc.strerror}
                break
        elif policy != "other":
            why = realtime.hold_cpu_latency(0)
            if why:
                print(f"  {policy}: {why}")
                results[policy] = {"refused": why}
                break
        r = summary(wake_latencies(n))
        results[policy] = r
        print(f"  {policy:>24}: late by p50 {r['p50_us']:.0f} / p99 {r['p99_us']:.0f} / "
              f"p99.5 {r['p99_5_us']:.0f} / p99.9 {r['p99_9_us']:.0f} / max {r['max_us']:.0f}"
              f" us; {r['late_150us_pct']:.2f} % of wakes > 150 us, "
              f"{r['late_250us_pct']:.2f} % > 250 us")
    write("bench_wakeup", results)


if __name__ == "__main__":
    main()
