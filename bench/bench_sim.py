"""Offline core loop speed: simulated seconds per wall second (`msbs sim`, target >= 30x).

Prints one line per controller; writes bench/results/bench_sim.json.
"""

from __future__ import annotations

import time

from common import write

from msbs.loop.simulator import settings, simulate

TARGET = 30.0


def main() -> None:
    out = {}
    for controller in ("pid", "dfcf", "dfcf-current", "leso"):
        values = settings("paper-sim", "square", controller)
        best = float("inf")
        for _ in range(2):  # the better of two: make bench's budget
            t0 = time.perf_counter()
            simulate(values, 10.0)
            best = min(best, time.perf_counter() - t0)
        rtf = 10.0 / best
        out[controller] = {"wall_s_per_10s": round(best, 4), "real_time_factor": round(rtf, 1)}
        verdict = "meets" if rtf >= TARGET else "MISSES"
        print(
            f"sim {controller:13s} 10 s simulated in {best:.3f} s wall: {rtf:5.1f}x real time "
            f"({verdict} the {TARGET:.0f}x target)"
        )
    write("bench_sim", {"results": out})


if __name__ == "__main__":
    main()
