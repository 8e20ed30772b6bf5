"""Cost of the whole-loop stability check that parameter changes run (issue 12).

The check runs synchronously in rclpy's on-set-parameters callback, on the loop's
executor thread, so while it runs no command is sent: it must stay well under one
control period (500 us at 2 kHz). Prints per-call percentiles for each controller mode
and the ratio to one period; writes bench/results/stability_check.json.
"""

from __future__ import annotations

import os
import statistics
import time

from common import write
from msbs_bringup.simulator import settings
from msbs_controller.stability import check_stable

PERIOD_US = 500.0
CALLS = 200


def main() -> None:
    out: dict[str, object] = {}
    load = os.getloadavg()[0]
    print(f"load average (1 min) before the run: {load:.2f} on {os.cpu_count()} CPUs")
    for controller in ("pid", "dfcf", "dfcf-current", "leso"):
        values = settings("paper-sim", "square", controller)
        check_stable(values)  # warm up
        us = []
        for _ in range(CALLS):
            t0 = time.perf_counter_ns()
            check_stable(values)
            us.append((time.perf_counter_ns() - t0) / 1e3)
        us.sort()
        p50, p99 = statistics.median(us), us[int(0.99 * (len(us) - 1))]
        out[controller] = {"p50_us": round(p50, 1), "p99_us": round(p99, 1),
                           "max_us": round(us[-1], 1)}
        verdict = "under" if p99 < PERIOD_US else "OVER"
        print(f"check_stable {controller:13s} p50 {p50:7.1f} us  p99 {p99:7.1f} us  "
              f"max {us[-1]:7.1f} us  p99 = {p99 / PERIOD_US:.2f} periods ({verdict} one "
              f"{PERIOD_US:.0f} us period)")
    write("stability_check", {"load_avg_1min": load, "calls": CALLS, "results": out})


if __name__ == "__main__":
    main()
