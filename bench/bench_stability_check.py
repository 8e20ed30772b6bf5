"""Cost of the whole-loop stability check that parameter changes run (issue 12).

The check runs synchronously in rclpy's on-set-parameters callback, on the loop's
executor thread, so while it runs no command is sent: it must stay well under one
control period (500 us at 2 kHz). Prints per-call percentiles for each controller mode,
of the wall time and of the thread's CPU time (what the check itself costs, apart from
the machine's other load), with the ratio to one period; writes
bench/results/stability_check.json.
"""

from __future__ import annotations

import os
import statistics
import time

from common import write

from msbs.loop.simulator import settings
from msbs.loop.stability import check_stable

PERIOD_US = 500.0
CALLS = 200


def main() -> None:
    out: dict[str, object] = {}
    load = os.getloadavg()[0]
    print(f"load average (1 min) before the run: {load:.2f} on {os.cpu_count()} CPUs")
    for controller in ("pid", "dfcf", "dfcf-current", "leso"):
        values = settings("paper-sim", "square", controller)
        check_stable(values)  # warm up
        wall, cpu = [], []
        for _ in range(CALLS):
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            check_stable(values)
            cpu.append((time.thread_time_ns() - c0) / 1e3)
            wall.append((time.perf_counter_ns() - t0) / 1e3)
        row: dict[str, float] = {}
        for name, us in (("wall", wall), ("cpu", cpu)):
            us.sort()
            p50, p99 = statistics.median(us), us[int(0.99 * (len(us) - 1))]
            row |= {
                f"{name}_p50_us": round(p50, 1),
                f"{name}_p99_us": round(p99, 1),
                f"{name}_max_us": round(us[-1], 1),
            }
            verdict = "under" if p50 < PERIOD_US else "OVER"
            print(
                f"check_stable {controller:13s} {name:4s} p50 {p50:8.1f} us  p99 "
                f"{p99:8.1f} us  max {us[-1]:8.1f} us  p50 = {p50 / PERIOD_US:.2f} periods "
                f"({verdict} one {PERIOD_US:.0f} us period)"
            )
        out[controller] = row
    write("stability_check", {"load_avg_1min": load, "calls": CALLS, "results": out})


if __name__ == "__main__":
    main()
