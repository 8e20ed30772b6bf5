"""The lockstep graph in one process: the four loop nodes on one executor (as
tests/graph/test_nodes.py builds them), EventsExecutor against SingleThreadedExecutor.

Prints simulated seconds per wall second (target >= 2x) and CPU per step, and writes
bench/results/bench_lockstep_inproc.json. DDS discovery is off, so the graph neither sees
nor disturbs other graphs on the machine.
"""

from __future__ import annotations

import argparse
import os
import time

DT = 0.0005
TARGET = 2.0


def run(kind: str, seconds: float) -> dict[str, object]:
    import rclpy
    from rclpy.context import Context

    import msbs_graph as graph
    from msbs.loop.simulator import settings
    from msbs_bringup.node_params import node_parameters
    from msbs_bringup.node_registry import node_classes

    graph.middleware.use_profile()
    context = Context()
    rclpy.init(context=context)
    try:
        params = node_parameters(
            settings("paper-sim", "square", "dfcf"), {"lockstep": True, "executor": kind}
        )
        nodes = {
            name: cls(context=context, parameter_overrides=graph.overrides(params[name]))
            for name, cls in node_classes().items()
        }
        executor = graph.make_executor(kind, context)
        for n in nodes.values():
            executor.add_node(n)  # type: ignore[attr-defined]
        plant = nodes["plant"].plant  # type: ignore[attr-defined]
        start = time.monotonic() + 60.0
        while plant.k < 10:  # discovery and step 0 first: not part of the rate
            if time.monotonic() > start:
                raise SystemExit(f"lockstep graph ({kind}) did not start within 60 s")
            executor.spin_once(timeout_sec=0.05)  # type: ignore[attr-defined]
        k0, t0, c0 = plant.k, time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < seconds:
            executor.spin_once(timeout_sec=0.05)  # type: ignore[attr-defined]
        wall, cpu, steps = time.perf_counter() - t0, time.process_time() - c0, plant.k - k0
        executor.shutdown()  # type: ignore[attr-defined]
        for n in nodes.values():
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return {
        "executor": kind,
        "wall_s": wall,
        "steps": steps,
        "steps_per_s": steps / wall,
        "real_time_factor": steps * DT / wall,
        "cpu_us_per_step": 1e6 * cpu / steps,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0, help="wall seconds per executor")
    args = ap.parse_args()
    # Discovery off: the nodes share this process's participant and still match, and no
    # other graph on the machine (tests, other runs) can see this one or be seen.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    from common import write

    results: dict[str, object] = {}
    print("lockstep graph in one process, square load, controller dfcf")
    for kind in ("events", "single"):
        r = run(kind, args.seconds)
        results[kind] = r
        verdict = "meets" if float(r["real_time_factor"]) >= TARGET else "MISSES"  # type: ignore[arg-type]
        print(
            f"  lockstep in-process [{kind:>6}] {r['real_time_factor']:.2f}x real time "
            f"({r['steps_per_s']:.0f} steps/s, {r['cpu_us_per_step']:.0f} us CPU per step; "
            f"{verdict} the {TARGET:g}x target)"
        )
    ratio = float(results["events"]["real_time_factor"]) / float(
        results["single"]["real_time_factor"]
    )  # type: ignore[index]
    results["events_vs_single"] = {"lockstep_speed": ratio}
    print(f"  EventsExecutor vs SingleThreaded: lockstep {ratio:.2f}x faster")
    write("bench_lockstep_inproc", results)


if __name__ == "__main__":
    main()
