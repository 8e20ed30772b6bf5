"""The price of one process hop at 2 kHz in rclpy + Fast DDS, with no msbs code in it.

What part of a loop node's CPU per cycle is its own, and what part is the middleware
and the kernel? Two processes exchange the loop's own messages the way the plant and the
CCD do, with the loop's QoS and the msbs wire path (serialized publish and take):

- `ticker`: every 500 us (absolute deadlines, as the plant's Ticker) takes the newest
  reply (a polled input, as the plant takes its command) and publishes a PlantState;
- `echo`: an EventsExecutor callback per PlantState (an executed input, as the CCD's)
  that publishes a PositionMeasurement back, and nothing else: no model, no statistics,
  no diagnostics.

Each process measures its own CPU time (every thread: Fast DDS's listener and event
threads too) from its first message to its last, over the messages; the JSON and the
printout set them beside a loop node's `process_cpu_per_cycle_us` (ccd_sensor ~ echo,
plant ~ ticker). Scheduling as the loop's default (normal) unless --rt (SCHED_FIFO 80,
cpu_dma_latency 0, as `--set thread_priority=80 --set cpu_dma_latency=0`).

    scripts/in-env python bench/bench_hop.py [--seconds 6] [--rt]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from common import isolated_env, write

PERIOD_NS = 500_000
IN, OUT = "/msbs_bench/hop/state", "/msbs_bench/hop/position"


def _role(role: str, seconds: float, rt: bool) -> dict[str, object]:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from msbs.runtime import realtime
    from msbs_graph import middleware, wire
    from msbs_graph.endpoints import Outlet, Polled
    from msbs_graph.process import make_executor
    from msbs_graph.qos import input_qos, publisher_qos
    from msbs_interfaces.msg import PlantState, PositionMeasurement

    refused = []
    if rt:
        refused = [w for w in (realtime.hold_cpu_latency(0), realtime.set_fifo_priority(80)) if w]
    middleware.use_profile()
    rclpy.init()
    node = rclpy.create_node(f"hop_{role}", enable_rosout=False)
    executor = make_executor("events", node.context)
    executor.add_node(node)  # type: ignore[attr-defined]
    count = 0
    cpu0 = cpu1 = 0.0
    state = wire.codec(PlantState).pack(0, 0, "", 0, *([0.0] * 6), True, False)
    position = wire.codec(PositionMeasurement).pack(0, 0, "", 0, 0.0, True)
    if role == "echo":
        out = Outlet(node.create_publisher(PositionMeasurement, OUT, publisher_qos()), OUT)

        def on_state(_raw: bytes) -> None:
            nonlocal count, cpu0, cpu1
            out.publish(position)
            cpu1 = time.process_time()
            if count == 0:
                cpu0 = cpu1
            count += 1

        node.create_subscription(PlantState, IN, on_state, input_qos(False), raw=True)
        last = time.monotonic()
        try:
            while time.monotonic() - last < (30.0 if count == 0 else 1.0):
                before = count
                executor.spin_once(timeout_sec=0.1)  # type: ignore[attr-defined]
                if count != before:
                    last = time.monotonic()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
    else:
        pub = Outlet(node.create_publisher(PlantState, IN, publisher_qos()), IN)
        # On a node no executor spins (as LoopNode.polled): taken, never dispatched.
        passive = rclpy.create_node("hop_ticker_inputs", enable_rosout=False)
        reply = Polled(passive, PositionMeasurement, OUT, input_qos(False))
        while pub.pub.get_subscription_count() == 0 or reply.get_publisher_count() == 0:  # type: ignore[attr-defined]
            executor.spin_once(timeout_sec=0.05)  # type: ignore[attr-defined]
        time.sleep(0.5)  # both ends matched both ways
        n = round(seconds * 1e9 / PERIOD_NS)
        deadline = time.monotonic_ns()
        cpu0 = time.process_time()
        for _ in range(n):
            deadline += PERIOD_NS
            while (left := deadline - time.monotonic_ns()) > 0:
                executor.spin_once(timeout_sec=left * 1e-9)  # type: ignore[attr-defined]
            reply.latest()
            pub.publish(state)
            count += 1
        cpu1 = time.process_time()
    node.destroy_node()
    rclpy.try_shutdown()
    return {
        "role": role,
        "messages": count,
        "cpu_us_per_message": 1e6 * (cpu1 - cpu0) / max(count - 1, 1),
        "scheduling": "fifo 80, cpu_dma_latency 0" if rt and not refused else "other",
        "refused": refused,
    }


def measure(seconds: float, rt: bool) -> dict[str, object]:
    """Run echo and ticker in processes of their own; their figures."""
    env = isolated_env()
    argv = [sys.executable, __file__, "--seconds", str(seconds)] + (["--rt"] if rt else [])
    procs = {
        role: subprocess.Popen(
            [*argv, "--role", role],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        for role in ("echo", "ticker")
    }
    out: dict[str, object] = {}
    try:
        for role, p in procs.items():
            stdout, _ = p.communicate(timeout=60 + 3 * seconds)
            out[role] = json.loads(stdout.strip().splitlines()[-1])
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--rt", action="store_true", help="SCHED_FIFO 80 and cpu_dma_latency 0")
    ap.add_argument("--role", choices=("echo", "ticker"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role:
        print(json.dumps(_role(args.role, args.seconds, args.rt)))
        return
    load = os.getloadavg()[0]
    rows = {}
    for rt in (False, True):
        r = measure(args.seconds, rt)
        e, t = r["echo"], r["ticker"]
        label = "rt" if rt else "normal"
        rows[label] = r
        print(
            f"hop, {label} scheduling ({e['scheduling']}): echo {e['cpu_us_per_message']:.0f} us "  # type: ignore[index]
            f"of CPU per message ({e['messages']} of {t['messages']} received), ticker "  # type: ignore[index]
            f"{t['cpu_us_per_message']:.0f} us per tick"  # type: ignore[index]
            + (f"; refused: {'; '.join(e['refused'])}" if e["refused"] else "")  # type: ignore[index]
        )
    print(
        f"bench_hop: load {load:.2f} -> {os.getloadavg()[0]:.2f}; compare with the loop nodes' "
        "process_cpu_per_cycle_us (ccd_sensor ~ echo, plant ~ ticker) in the same minutes"
    )
    write("bench_hop", {"seconds": args.seconds, "rows": rows, "load": load})


if __name__ == "__main__":
    main()
